//! Measurements that print figures (never asserted by timed tests): the learned tracker's
//! per-stage latency, shared by `bevtrack bench learned` and the experiment report.

pub mod latency;
