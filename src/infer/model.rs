use std::borrow::Cow;
use std::path::{Path, PathBuf};

use ort::session::{Session, SessionInputValue};
use ort::value::ValueType;

use super::runtime::environment;
use crate::error::{Error, Result};

/// One named float tensor of a model's signature; `-1` marks a dynamic dimension.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<i64>,
}

impl TensorSpec {
    pub fn new(name: &str, shape: &[i64]) -> Self {
        TensorSpec {
            name: name.to_string(),
            shape: shape.to_vec(),
        }
    }
}

/// The inputs and outputs a model file must have, in order.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Signature {
    pub inputs: Vec<TensorSpec>,
    pub outputs: Vec<TensorSpec>,
}

impl Signature {
    /// Whether a file whose ONNX Runtime signature is `actual` can stand for `self`: the same
    /// names, inputs exactly alike (dynamic dimensions included: a model exported with a fixed
    /// batch where a dynamic one is expected would fail later, under load), and outputs alike
    /// except where ONNX Runtime cannot infer a dimension (e.g. after a Reshape of a symbolic
    /// shape); those are checked on every run instead ([`OnnxModel::run`]).
    pub fn admits(&self, actual: &Signature) -> bool {
        let outputs_fit = self.outputs.len() == actual.outputs.len()
            && self.outputs.iter().zip(&actual.outputs).all(|(e, a)| {
                e.name == a.name
                    && e.shape.len() == a.shape.len()
                    && e.shape
                        .iter()
                        .zip(&a.shape)
                        .all(|(e, a)| e == a || *a == -1)
            });
        self.inputs == actual.inputs && outputs_fit
    }
}

impl std::fmt::Display for Signature {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let side = |specs: &[TensorSpec]| {
            specs
                .iter()
                .map(|s| format!("{}{:?}", s.name, s.shape))
                .collect::<Vec<_>>()
                .join(", ")
        };
        write!(f, "({}) -> ({})", side(&self.inputs), side(&self.outputs))
    }
}

/// A dense float32 tensor (row-major).
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub shape: Vec<i64>,
    pub data: Vec<f32>,
}

impl Tensor {
    pub fn new(shape: Vec<i64>, data: Vec<f32>) -> Result<Tensor> {
        let expected: i64 = shape.iter().product();
        if shape.iter().any(|d| *d < 0) || expected as usize != data.len() {
            return Err(Error::InvalidArgument(format!(
                "tensor of shape {shape:?} needs {expected} values, got {}",
                data.len()
            )));
        }
        Ok(Tensor { shape, data })
    }
}

/// A loaded ONNX model with a verified signature. `run` takes `&mut self` (ONNX Runtime's
/// sessions are not safe to run concurrently): give each worker its own model.
pub struct OnnxModel {
    path: PathBuf,
    signature: Signature,
    session: Session,
}

/// Whether a concrete input shape fits a signature shape (`-1` takes any size).
fn shape_fits(spec: &[i64], given: &[i64]) -> bool {
    spec.len() == given.len() && spec.iter().zip(given).all(|(s, g)| *s == -1 || s == g)
}

fn outlet_specs(outlets: &[ort::value::Outlet]) -> std::result::Result<Vec<TensorSpec>, String> {
    outlets
        .iter()
        .map(|o| match o.dtype() {
            ValueType::Tensor { ty, shape, .. } => {
                if *ty != ort::value::TensorElementType::Float32 {
                    return Err(format!("{} is {ty}, expected float32", o.name()));
                }
                Ok(TensorSpec {
                    name: o.name().to_string(),
                    shape: shape.iter().copied().collect(),
                })
            }
            other => Err(format!(
                "{} is {other}, expected a float32 tensor",
                o.name()
            )),
        })
        .collect()
}

impl OnnxModel {
    /// Loads `path` and checks it against `expected`; `intra_threads` sizes ONNX Runtime's
    /// intra-op pool for this session ([`super::SHARED_POOL`]: the process's shared one).
    pub fn load(path: &Path, expected: &Signature, intra_threads: usize) -> Result<OnnxModel> {
        if !path.is_file() {
            return Err(Error::Model {
                path: path.to_path_buf(),
                message: "model file not found".into(),
                expected: expected.to_string(),
            });
        }
        Self::load_with(path, expected, intra_threads, |b| b.commit_from_file(path))
    }

    /// [`OnnxModel::load`] of a model already read into memory (e.g. once, after its checksum
    /// was verified, for many sessions); `path` names it in errors.
    pub fn load_from_memory(
        path: &Path,
        bytes: &[u8],
        expected: &Signature,
        intra_threads: usize,
    ) -> Result<OnnxModel> {
        Self::load_with(path, expected, intra_threads, |b| {
            b.commit_from_memory(bytes)
        })
    }

    fn load_with(
        path: &Path,
        expected: &Signature,
        intra_threads: usize,
        commit: impl FnOnce(&mut ort::session::builder::SessionBuilder) -> ort::Result<Session>,
    ) -> Result<OnnxModel> {
        let env = environment(None)?;
        let fail = |message: String| Error::Model {
            path: path.to_path_buf(),
            message,
            expected: expected.to_string(),
        };
        let session = Session::builder(env)
            .and_then(|b| {
                if intra_threads == super::runtime::SHARED_POOL {
                    return Ok(b);
                }
                let own: ort::Result<_> = b.with_independent_thread_pool().map_err(Into::into);
                own?.with_intra_threads(intra_threads)
                    .map_err(ort::Error::from)
            })
            // A tracker runs three sessions one after another, each with its own intra-op pool;
            // spinning pool threads of the idle ones would steal the cores of the busy one
            // (measured: RPN 46.6 ms with spinning vs 31.5 ms single-threaded at 2 threads).
            .and_then(|b| b.with_intra_op_spinning(false).map_err(ort::Error::from))
            // ONNX Runtime's CPU arena keeps the largest batch's tensors for the life of the
            // session, so one spike (1,024 PointNet candidates) held the server's memory up; with
            // plain malloc the reaper's trim hands it back, at no measurable CPU cost
            // (docs/serving.md, "Memory").
            .and_then(|b| {
                b.with_execution_providers([ort::ep::CPU::default()
                    .with_arena_allocator(false)
                    .build()])
                    .map_err(ort::Error::from)
            })
            .and_then(|mut b| commit(&mut b))
            .map_err(|e| fail(format!("ONNX Runtime cannot load it: {e}")))?;
        let actual = Signature {
            inputs: outlet_specs(session.inputs()).map_err(fail)?,
            outputs: outlet_specs(session.outputs()).map_err(fail)?,
        };
        if !expected.admits(&actual) {
            return Err(fail(format!("its signature is {actual}")));
        }
        Ok(OnnxModel {
            path: path.to_path_buf(),
            signature: expected.clone(),
            session,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn signature(&self) -> &Signature {
        &self.signature
    }

    /// Runs the model on `inputs` (in signature order) and returns every output in signature
    /// order. A non-finite output value is an error: it must never become a box.
    pub fn run(&mut self, inputs: &[Tensor]) -> Result<Vec<Tensor>> {
        if inputs.len() != self.signature.inputs.len() {
            return Err(Error::Inference(format!(
                "{}: {} inputs given, the model takes {}",
                self.path.display(),
                inputs.len(),
                self.signature.inputs.len()
            )));
        }
        let mut feed: Vec<(Cow<'_, str>, SessionInputValue<'_>)> = Vec::with_capacity(inputs.len());
        for (spec, t) in self.signature.inputs.iter().zip(inputs) {
            if !shape_fits(&spec.shape, &t.shape) {
                return Err(Error::Inference(format!(
                    "{}: input {} has shape {:?}, the model takes {:?}",
                    self.path.display(),
                    spec.name,
                    t.shape,
                    spec.shape
                )));
            }
            let value = ort::value::Tensor::from_array((t.shape.clone(), t.data.clone()))
                .map_err(|e| Error::Inference(format!("input {}: {e}", spec.name)))?;
            feed.push((Cow::Owned(spec.name.clone()), value.into()));
        }
        let path = self.path.clone();
        let outputs = self
            .session
            .run(feed)
            .map_err(|e| Error::Inference(format!("{}: {e}", path.display())))?;
        let mut result = Vec::with_capacity(self.signature.outputs.len());
        for spec in &self.signature.outputs {
            let value = outputs.get(&spec.name).ok_or_else(|| {
                Error::Inference(format!("{}: output {} missing", path.display(), spec.name))
            })?;
            let (shape, data) = value.try_extract_tensor::<f32>().map_err(|e| {
                Error::Inference(format!("{}: output {}: {e}", path.display(), spec.name))
            })?;
            if !shape_fits(&spec.shape, shape) {
                return Err(Error::Inference(format!(
                    "{}: output {} has shape {:?}, the model declares {:?}",
                    path.display(),
                    spec.name,
                    &shape[..],
                    spec.shape
                )));
            }
            if let Some(i) = data.iter().position(|v| !v.is_finite()) {
                return Err(Error::Inference(format!(
                    "{}: output {} has a non-finite value at index {i}",
                    path.display(),
                    spec.name
                )));
            }
            result.push(Tensor {
                shape: shape.iter().copied().collect(),
                data: data.to_vec(),
            });
        }
        Ok(result)
    }
}
