use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::error::{Error, Result};

/// The ONNX Runtime release the project is built and tested against.
pub const ORT_VERSION: &str = "1.31.1";

static ENVIRONMENT: OnceLock<std::result::Result<ort::environment::Environment, String>> =
    OnceLock::new();

/// Where to find `libonnxruntime`: `BEVTRACK_ORT_LIB`, then `ORT_DYLIB_PATH`, then the copy
/// `scripts/fetch-ort.sh` puts under `third_party/onnxruntime/` (next to the executable's
/// checkout, or in the source tree the crate was built from).
pub fn default_library_path() -> PathBuf {
    for var in ["BEVTRACK_ORT_LIB", "ORT_DYLIB_PATH"] {
        if let Some(p) = std::env::var_os(var) {
            return PathBuf::from(p);
        }
    }
    let file = format!("third_party/onnxruntime/libonnxruntime.so.{ORT_VERSION}");
    let from_exe = std::env::current_exe().ok().and_then(|exe| {
        exe.ancestors()
            .map(|dir| dir.join(&file))
            .find(|candidate| candidate.exists())
    });
    from_exe.unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join(file))
}

/// Sessions loaded with this many intra-op threads run on the environment's one pool of a
/// thread per core, shared by every such session of the process: a lone caller gets every
/// core, several callers at once share them instead of oversubscribing.
pub const SHARED_POOL: usize = 0;

/// The process-wide ONNX Runtime environment, loaded once from `library` (or
/// [`default_library_path`]), with the shared intra-op pool of [`SHARED_POOL`] sessions. Later calls return the same environment whatever path they pass:
/// a process can hold only one ONNX Runtime.
pub fn environment(library: Option<&Path>) -> Result<&'static ort::environment::Environment> {
    let result = ENVIRONMENT.get_or_init(|| {
        let path = library.map(Path::to_path_buf).unwrap_or_else(default_library_path);
        if !path.exists() {
            return Err(format!(
                "ONNX Runtime library {} not found (run scripts/fetch-ort.sh, or set BEVTRACK_ORT_LIB)",
                path.display()
            ));
        }
        let builder = ort::init_from(&path)
            .map_err(|e| format!("cannot load ONNX Runtime from {}: {e}", path.display()))?;
        // After init_from: the options are made by the library it loaded.
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let pool = ort::environment::GlobalThreadPoolOptions::default()
            .with_intra_threads(cores)
            .and_then(|p| p.with_spin_control(false))
            .map_err(|e| format!("cannot set up ONNX Runtime's shared thread pool: {e}"))?;
        builder
            .with_name("bevtrack")
            .with_global_thread_pool(pool)
            .build()
            .map_err(|e| format!("cannot start ONNX Runtime from {}: {e}", path.display()))
    });
    result.as_ref().map_err(|e| Error::Inference(e.clone()))
}
