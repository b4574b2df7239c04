//! Loading ONNX Runtime (`ort` with `load-dynamic`) and building sessions with the configured
//! execution provider.
//!
//! The shared library is looked up, in order: the config's `runtime_path`, `ORT_DYLIB_PATH`,
//! then `.ort/libonnxruntime.so.1.31.1` (or `.ort/libonnxruntime.so`) in the current directory,
//! beside the executable and its parents (so `target/debug/...` finds the workspace's `.ort/`),
//! and in this crate's source folder. `scripts/install_onnxruntime.sh` puts it in `.ort/`.
//! The library is loaded once per process; later calls reuse it (ONNX Runtime cannot be
//! unloaded), and a later call naming a different file gets an error saying so.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::environment::Environment;
use ort::ep::{self, ExecutionProvider};
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;

use crate::perception::PerceptionError;

use super::config::{ExecutionProviderConfig, OnnxConfig};

/// The file name `scripts/install_onnxruntime.sh` installs.
pub const RUNTIME_FILE: &str = "libonnxruntime.so.1.31.1";

/// The environment variable `ort` and we read for the library path.
pub const RUNTIME_ENV: &str = "ORT_DYLIB_PATH";

/// Where the runtime library was found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RuntimeSource {
    /// The config's `runtime_path`.
    Config(PathBuf),
    /// `ORT_DYLIB_PATH`.
    Env(PathBuf),
    /// A `.ort/` folder.
    LocalFolder(PathBuf),
}

impl RuntimeSource {
    /// The library file.
    pub fn path(&self) -> &Path {
        match self {
            Self::Config(p) | Self::Env(p) | Self::LocalFolder(p) => p,
        }
    }
}

/// The `.ort/` folders searched, in order.
pub fn local_runtime_dirs() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        dirs.push(cwd.join(".ort"));
    }
    if let Ok(exe) = std::env::current_exe() {
        for dir in exe.ancestors().skip(1).take(5) {
            dirs.push(dir.join(".ort"));
        }
    }
    dirs.push(Path::new(env!("CARGO_MANIFEST_DIR")).join(".ort"));
    dirs.dedup();
    dirs
}

/// Finds the ONNX Runtime library: `runtime_path`, then `ORT_DYLIB_PATH`, then `.ort/`. The
/// error names all three places and the install script.
pub fn find_runtime(runtime_path: Option<&Path>) -> Result<RuntimeSource, PerceptionError> {
    if let Some(p) = runtime_path {
        if p.is_file() {
            return Ok(RuntimeSource::Config(p.to_path_buf()));
        }
        return Err(PerceptionError::File {
            path: p.to_path_buf(),
            what: "runtime_path: the ONNX Runtime library is not there".into(),
        });
    }
    let env = std::env::var_os(RUNTIME_ENV)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from);
    if let Some(p) = &env
        && p.is_file()
    {
        return Ok(RuntimeSource::Env(p.clone()));
    }
    let dirs = local_runtime_dirs();
    for dir in &dirs {
        for name in [RUNTIME_FILE, "libonnxruntime.so"] {
            let p = dir.join(name);
            if p.is_file() {
                return Ok(RuntimeSource::LocalFolder(p));
            }
        }
    }
    let env_text = match &env {
        Some(p) => format!("{RUNTIME_ENV}={} (no such file)", p.display()),
        None => format!("{RUNTIME_ENV} (unset)"),
    };
    let dirs_text: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
    Err(PerceptionError::Startup(format!(
        "ONNX Runtime library not found: looked at the config's runtime_path (unset), {env_text}, \
         and {RUNTIME_FILE} in the .ort folders [{}]; run scripts/install_onnxruntime.sh",
        dirs_text.join(", ")
    )))
}

struct Loaded {
    path: PathBuf,
    environment: Environment,
}

static LOADED: OnceLock<Loaded> = OnceLock::new();
static LOADING: Mutex<()> = Mutex::new(());

/// Loads the library (once per process) and returns the shared environment.
pub fn environment(source: &RuntimeSource) -> Result<Environment, PerceptionError> {
    let wanted = source.path();
    if let Some(l) = LOADED.get() {
        return check_same(l, wanted);
    }
    // Serialise the first load; `ort` keeps the library in a process-wide cell.
    let _guard = LOADING.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(l) = LOADED.get() {
        return check_same(l, wanted);
    }
    let builder = ort::init_from(wanted).map_err(|e| PerceptionError::File {
        path: wanted.to_path_buf(),
        what: format!("cannot load ONNX Runtime: {e}"),
    })?;
    let environment = builder
        .with_name("pickcell")
        .build()
        .map_err(|e| PerceptionError::Startup(format!("ONNX Runtime environment: {e}")))?;
    let loaded = LOADED.get_or_init(|| Loaded {
        path: wanted.to_path_buf(),
        environment,
    });
    tracing::info!(path = %loaded.path.display(), "ONNX Runtime loaded");
    Ok(loaded.environment.clone())
}

fn check_same(l: &Loaded, wanted: &Path) -> Result<Environment, PerceptionError> {
    let same = l.path == wanted
        || matches!((l.path.canonicalize(), wanted.canonicalize()), (Ok(a), Ok(b)) if a == b);
    if same {
        Ok(l.environment.clone())
    } else {
        Err(PerceptionError::Startup(format!(
            "ONNX Runtime is already loaded from {} in this process; cannot also load {}",
            l.path.display(),
            wanted.display()
        )))
    }
}

/// Execution providers the loaded runtime was built with (ONNX Runtime's names, e.g.
/// `CPUExecutionProvider`, `CUDAExecutionProvider`).
pub fn available_providers() -> Result<Vec<&'static str>, PerceptionError> {
    let check =
        |name: &'static str, ok: ort::Result<bool>| -> Result<Option<&'static str>, PerceptionError> {
            ok.map(|yes| yes.then_some(name))
                .map_err(|e| PerceptionError::Startup(format!("querying execution providers: {e}")))
        };
    Ok([
        check("CPUExecutionProvider", ep::CPU::is_available())?,
        check("CUDAExecutionProvider", ep::CUDA::is_available())?,
        check("TensorrtExecutionProvider", ep::TensorRT::is_available())?,
    ]
    .into_iter()
    .flatten()
    .collect())
}

/// Builds a session for `cfg.model` on `env` with the configured provider and threads.
/// Errors name the model file; a provider the runtime lacks is an error, never a fall-back.
pub fn build_session(env: &Environment, cfg: &OnnxConfig) -> Result<Session, PerceptionError> {
    let model = &cfg.model;
    let file_err = |what: String| PerceptionError::File {
        path: model.clone(),
        what,
    };
    let bytes = std::fs::read(model).map_err(|e| file_err(format!("cannot read the model: {e}")))?;
    let startup = |what: String| PerceptionError::Startup(format!("{}: {what}", model.display()));
    let mut builder = Session::builder(env)
        .map_err(|e| startup(format!("session builder: {e}")))?
        .with_optimization_level(GraphOptimizationLevel::All)
        .map_err(|e| startup(format!("optimisation level: {e}")))?
        .with_intra_threads(cfg.intra_threads)
        .map_err(|e| startup(format!("intra_threads = {}: {e}", cfg.intra_threads)))?;
    let absent = |kind: &str, name: &str| {
        PerceptionError::Startup(format!(
            "execution_provider = {kind}: the loaded ONNX Runtime has no {name} (install the \
             onnxruntime-gpu build: ORT_WHEEL=onnxruntime-gpu scripts/install_onnxruntime.sh)"
        ))
    };
    let providers = match &cfg.execution_provider {
        ExecutionProviderConfig::Cpu => Vec::new(),
        ExecutionProviderConfig::Cuda { device_id } => {
            if !ep::CUDA::is_available().unwrap_or(false) {
                return Err(absent("cuda", "CUDAExecutionProvider"));
            }
            vec![
                ep::CUDA::default()
                    .with_device_id(*device_id)
                    .build()
                    .error_on_failure(),
            ]
        }
        ExecutionProviderConfig::TensorRt {
            device_id,
            engine_cache_dir,
            fp16,
        } => {
            if !ep::TensorRT::is_available().unwrap_or(false) {
                return Err(absent("tensorrt", "TensorrtExecutionProvider"));
            }
            std::fs::create_dir_all(engine_cache_dir).map_err(|e| PerceptionError::File {
                path: engine_cache_dir.clone(),
                what: format!("execution_provider.engine_cache_dir: {e}"),
            })?;
            vec![
                ep::TensorRT::default()
                    .with_device_id(*device_id)
                    .with_fp16(*fp16)
                    .with_engine_cache(true)
                    .with_engine_cache_path(engine_cache_dir.display())
                    .with_timing_cache(true)
                    .with_timing_cache_path(engine_cache_dir.display())
                    .build()
                    .error_on_failure(),
                ep::CUDA::default()
                    .with_device_id(*device_id)
                    .build()
                    .error_on_failure(),
            ]
        }
    };
    if !providers.is_empty() {
        builder = builder.with_execution_providers(providers).map_err(|e| {
            startup(format!(
                "execution provider {}: {e}",
                cfg.execution_provider.kind()
            ))
        })?;
    }
    builder
        .commit_from_memory(&bytes)
        .map_err(|e| file_err(format!("not a loadable ONNX model: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_configured_path_that_does_not_exist_is_named() {
        let err = find_runtime(Some(Path::new("/nonexistent/libonnxruntime.so"))).expect_err("missing");
        let text = err.to_string();
        assert!(
            text.contains("/nonexistent/libonnxruntime.so") && text.contains("runtime_path"),
            "{text}"
        );
    }
}
