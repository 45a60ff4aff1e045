//! ONNX Runtime inference: the runtime library loaded at run time (`load-dynamic`, the library
//! from the PyPI `onnxruntime` wheel that `scripts/fetch-ort.sh` fetches), and models whose
//! input/output signature is checked at load time so a wrong file fails at start-up, naming
//! itself and what was expected.

mod model;
mod runtime;

pub use model::{OnnxModel, Signature, Tensor, TensorSpec};
pub use runtime::{SHARED_POOL, default_library_path, environment};
