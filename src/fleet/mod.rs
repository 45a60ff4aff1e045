//! Clients of the tracking service that drive many sessions at once.
//!
//! - [`route`]: which server a session goes to (rendezvous hashing of the session key).
//! - [`connect`]: channels to the servers, readiness waits, request metadata.
//! - [`eval`]: fleet evaluation — every tracklet of a data set streamed to the servers over
//!   `Track`, producing the same [`crate::eval::FrameRecord`]s as the local evaluator.
//! - [`scene`]: fleet evaluation by scene — one multi-target session per scene, every
//!   tracklet a target, the same records again.
//! - [`load`]: the load benchmark (frames/s, latency percentiles, batch sizes).
//! - [`failover`]: the failover benchmark (a server killed mid-run; frames lost, boxes
//!   changed, resume times).

pub mod attack;
pub mod connect;
pub mod eval;
pub mod failover;
pub mod load;
pub mod route;
pub mod scene;

pub use connect::{Access, Fleet, ServerHandle};
pub use eval::{FleetOptions, evaluate};
pub use scene::evaluate_by_scene;
