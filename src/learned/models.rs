//! The three exported graphs: read and verified once per process ([`ModelBundle`]), then one set
//! of ONNX Runtime sessions per tracker ([`LearnedModels`]; a session's `run` takes `&mut self`).

use std::path::{Path, PathBuf};

use super::config::LearnedConfig;
use super::manifest::Manifest;
use crate::config::Config;
use crate::error::{Error, Result};
use crate::infer::{OnnxModel, Signature, TensorSpec};
use crate::kitti::ObjectClass;

pub const TEMPLATE: &str = "template";
pub const SEARCH: &str = "search_rpn";
pub const POINTNET: &str = "pointnet";
pub const GRAPH_NAMES: [&str; 3] = [TEMPLATE, SEARCH, POINTNET];

/// Where models are looked for: `BEVTRACK_MODELS`, else `models/` of the source tree.
pub fn default_models_dir() -> PathBuf {
    std::env::var_os("BEVTRACK_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

/// The signature each graph must have, from our configuration; `kernel` is the correlation
/// kernels' length (backbone width × template feature area), which depends on the trained
/// network width and is therefore taken from the manifest.
pub fn expected_signatures(config: &LearnedConfig, kernel: i64) -> [Signature; 3] {
    let c = config.bev.channels() as i64;
    let m = config.bev.model_size_px as i64;
    let s = config.bev.search_size_px as i64;
    let k = config.rpn.anchor_count as i64;
    let ss = config.rpn.score_size as i64;
    let e = config.embedding_dim() as i64;
    let kernels = || {
        vec![
            TensorSpec::new("cls_kernel", &[-1, k, kernel]),
            TensorSpec::new("reg_kernel", &[-1, 2 * k, kernel]),
        ]
    };
    let mut search_inputs = vec![TensorSpec::new("search_bev", &[-1, c, s, s])];
    search_inputs.extend(kernels());
    [
        Signature {
            inputs: vec![TensorSpec::new("model_bev", &[-1, c, m, m])],
            outputs: kernels(),
        },
        Signature {
            inputs: search_inputs,
            outputs: vec![
                TensorSpec::new("cls_prob", &[-1, k, ss, ss]),
                TensorSpec::new("reg", &[-1, 2 * k, ss, ss]),
            ],
        },
        Signature {
            inputs: vec![TensorSpec::new("points", &[-1, -1, 3])],
            outputs: vec![TensorSpec::new("embedding", &[-1, e])],
        },
    ]
}

/// What a manifest that agrees with our configuration declares.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedManifest {
    /// PointNet input size the model was trained with (`config.siamese3d.points`).
    pub shape_points: usize,
    /// The signature of each of [`GRAPH_NAMES`], as declared and as our configuration expects.
    pub signatures: [Signature; 3],
}

/// Everything about a manifest that can be checked without its graph files: the configuration
/// it was exported with agrees with ours, the trained point count, and each graph's declared
/// signature equals the one our configuration expects.
pub fn check_manifest(manifest: &Manifest, ours: &LearnedConfig) -> Result<CheckedManifest> {
    manifest.check_config(ours)?;
    let shape_points = manifest.trained_points()?;
    let template = manifest.graph(TEMPLATE)?;
    let kernel = template
        .outputs
        .first()
        .and_then(|o| o.shape.last().copied())
        .filter(|&d| d > 0)
        .ok_or_else(|| {
            Error::invalid_file(
                &manifest.path,
                "graphs.template.outputs[0] has no positive kernel length",
            )
        })?;
    let signatures = expected_signatures(ours, kernel);
    for (name, signature) in GRAPH_NAMES.into_iter().zip(&signatures) {
        let entry = manifest.graph(name)?;
        let declared = Signature {
            inputs: entry.inputs.clone(),
            outputs: entry.outputs.clone(),
        };
        if declared != *signature {
            return Err(Error::invalid_file(
                &manifest.path,
                format!(
                    "graph {name} is declared {declared}, our configuration expects {signature}"
                ),
            ));
        }
    }
    Ok(CheckedManifest {
        shape_points,
        signatures,
    })
}

struct GraphFile {
    path: PathBuf,
    bytes: Vec<u8>,
    /// What the manifest and our configuration say; ONNX Runtime checks the file against it at
    /// load and every run's outputs against it ([`Signature::admits`]).
    signature: Signature,
}

/// A verified model directory: the manifest, each graph's bytes (checked against its sha256)
/// and expected signature, our learned configuration, and the intra-op threads each tracker's
/// sessions get. Shared (behind an `Arc`) by every tracker of a process.
pub struct ModelBundle {
    pub manifest: Manifest,
    /// The class the set was trained for (Car where the manifest does not say); `config` is our
    /// configuration as that class sees it ([`Config::for_class`]).
    pub class: ObjectClass,
    pub config: LearnedConfig,
    /// PointNet input size the model was trained with (the manifest's `siamese3d.points`).
    pub shape_points: usize,
    pub intra_threads: usize,
    graphs: [GraphFile; 3],
}

impl std::fmt::Debug for ModelBundle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelBundle")
            .field("manifest", &self.manifest.path)
            .field("class", &self.class)
            .field("shape_points", &self.shape_points)
            .field("intra_threads", &self.intra_threads)
            .finish()
    }
}

impl ModelBundle {
    /// Reads and checks `dir`: manifest, config agreement (with the settings of the class the
    /// set was trained for), files and checksums, declared signatures, then loads one session
    /// of each graph so a file ONNX Runtime cannot run (or whose real signature differs) fails
    /// here, at start-up, naming itself.
    pub fn open(dir: &Path, config: &Config, intra_threads: usize) -> Result<ModelBundle> {
        let manifest = Manifest::read(dir)?;
        let class = manifest.trained_class()?.unwrap_or(ObjectClass::Car);
        let ours = LearnedConfig::from_config(&config.for_class(class)?)?;
        let CheckedManifest {
            shape_points,
            signatures,
        } = check_manifest(&manifest, &ours)?;
        let mut graphs = Vec::with_capacity(3);
        for (name, signature) in GRAPH_NAMES.into_iter().zip(signatures) {
            let (path, bytes) = manifest.read_verified(name)?;
            graphs.push(GraphFile {
                path,
                bytes,
                signature,
            });
        }
        let graphs: [GraphFile; 3] = match graphs.try_into() {
            Ok(g) => g,
            // The loop above pushes exactly one entry per graph name.
            Err(_) => unreachable!("three graphs"),
        };
        let bundle = ModelBundle {
            manifest,
            class,
            config: ours,
            shape_points,
            intra_threads,
            graphs,
        };
        bundle.check_template_outputs()?;
        Ok(bundle)
    }

    /// Loads every graph (ONNX Runtime checks each file's signature) and runs the template once
    /// on an empty raster: where its kernel dimensions are symbolic in the file (older exports),
    /// this is where a template of another width or anchor count fails, at start-up.
    fn check_template_outputs(&self) -> Result<()> {
        let g = &self.graphs[0];
        let mut template = self.sessions()?.template;
        let shape: Vec<i64> = g.signature.inputs[0]
            .shape
            .iter()
            .map(|&d| d.max(1))
            .collect();
        let zeros = crate::infer::Tensor::new(
            shape.clone(),
            vec![0.0; shape.iter().product::<i64>() as usize],
        )?;
        // The run checks each output's shape against the declared one.
        template.run(&[zeros]).map_err(|e| Error::Model {
            path: g.path.clone(),
            message: e.to_string(),
            expected: g.signature.to_string(),
        })?;
        Ok(())
    }

    /// A fresh set of sessions (one per tracker).
    pub fn sessions(&self) -> Result<LearnedModels> {
        self.sessions_with_threads(self.intra_threads)
    }

    /// A fresh session of one graph ([`TEMPLATE`], [`SEARCH`] or [`POINTNET`]).
    pub fn session(&self, name: &str) -> Result<OnnxModel> {
        self.session_with_threads(name, self.intra_threads)
    }

    /// A session of graph `name` with its own `intra_threads` (or the shared pool).
    pub fn session_with_threads(&self, name: &str, intra_threads: usize) -> Result<OnnxModel> {
        let i = GRAPH_NAMES
            .iter()
            .position(|n| *n == name)
            .ok_or_else(|| Error::InvalidArgument(format!("no graph named {name}")))?;
        let g = &self.graphs[i];
        OnnxModel::load_from_memory(&g.path, &g.bytes, &g.signature, intra_threads)
    }

    pub fn sessions_with_threads(&self, intra_threads: usize) -> Result<LearnedModels> {
        let load = |g: &GraphFile| {
            OnnxModel::load_from_memory(&g.path, &g.bytes, &g.signature, intra_threads)
        };
        Ok(LearnedModels {
            template: load(&self.graphs[0])?,
            search: load(&self.graphs[1])?,
            pointnet: load(&self.graphs[2])?,
        })
    }

    /// The sha256 of a graph file (for model reports).
    pub fn sha256(&self, name: &str) -> Option<&str> {
        self.manifest.graphs.get(name).map(|g| g.sha256.as_str())
    }
}

/// One tracker's sessions of the three graphs.
pub struct LearnedModels {
    pub template: OnnxModel,
    pub search: OnnxModel,
    pub pointnet: OnnxModel,
}

impl LearnedModels {
    /// Verifies `dir` against `config` and opens one set of sessions.
    pub fn load(dir: &Path, config: &Config, intra_threads: usize) -> Result<LearnedModels> {
        ModelBundle::open(dir, config, intra_threads)?.sessions()
    }
}
