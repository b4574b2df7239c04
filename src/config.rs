//! Typed configuration: load a TOML file (or the embedded default), validate every cross-field
//! rule, report every problem with its file and key, and only then build anything.
//!
//! Sections: `[camera]` (tagged by `kind`: `sim`, `scenes`, `bag`), `[detector]` (`kind`:
//! `model_free`, `mask_file`, `onnx`), `[localization]`, `[hand_eye]`, `[grasp]`, `[safety]`
//! and an optional `[robot]`. Unknown keys are errors. Units are in the key names.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::calibration::HandEyeConfig;
use crate::grasp::GraspConfig;
use crate::localize::LocalizationConfig;
pub use crate::problems::{Problem, Problems};

/// The configuration compiled into the binary: simulated camera, model-free detector.
pub const EMBEDDED_DEFAULT: &str = include_str!("../config/default.toml");

/// The name the embedded default goes by in messages.
pub const EMBEDDED_NAME: &str = "<embedded config/default.toml>";

/// The whole configuration of a cell.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The camera backend.
    pub camera: CameraConfig,
    /// The detector.
    pub detector: DetectorConfig,
    /// Point-cloud localization (DBSCAN, OBB, support plane).
    pub localization: LocalizationConfig,
    /// The camera's pose in the robot base frame.
    pub hand_eye: HandEyeSection,
    /// Grasp planning.
    pub grasp: GraspConfig,
    /// The robot, when the cell has one configured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<pickcell_ur::config::RobotConfig>,
    /// Safety limits every motion passes (workspace, speeds, joint limits, state age).
    pub safety: pickcell_ur::safety::SafetyConfig,
}

/// `[hand_eye]`: `base_from_camera` in one of the forms of [`HandEyeConfig`].
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandEyeSection {
    /// The camera's pose in the robot base frame.
    pub base_from_camera: HandEyeConfig,
}

/// `[camera]`, chosen by `kind`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum CameraConfig {
    /// The simulated scene (the embedded default).
    Sim(pickcell_camera::sim::SimConfig),
    /// Recorded scene folders (`color.png`, `depth.png`, `camera.json`).
    Scenes(pickcell_camera::recorded::ScenesConfig),
    /// A RealSense `.bag`.
    Bag(pickcell_camera::recorded::BagConfig),
}

/// `[detector]`, chosen by `kind`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum DetectorConfig {
    /// Ground-plane removal and organized segmentation, no model.
    ModelFree(crate::perception::model_free::ModelFreeConfig),
    /// Ground-truth masks from `instance_label.png`.
    MaskFile(crate::perception::mask_file::MaskFileConfig),
    /// An ONNX instance-segmentation or detection model.
    Onnx(crate::perception::onnx::OnnxConfig),
}

/// A config that cannot be used, with every problem found.
#[derive(Debug, Clone, thiserror::Error)]
pub struct ConfigError {
    /// The file (or [`EMBEDDED_NAME`]).
    pub file: PathBuf,
    /// The problems, at least one.
    pub problems: Vec<Problem>,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {} problem(s)", self.file.display(), self.problems.len())?;
        for p in &self.problems {
            write!(f, "\n  {}: {}: {}", self.file.display(), p.key, p.message)?;
        }
        Ok(())
    }
}

impl Config {
    /// The embedded default (simulated camera, model-free detector), validated.
    pub fn embedded_default() -> Result<Self, ConfigError> {
        Self::parse(EMBEDDED_DEFAULT, Path::new(EMBEDDED_NAME))
    }

    /// Loads and validates a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: path.to_path_buf(),
            problems: vec![Problem {
                key: "<file>".into(),
                message: format!("cannot read: {e}"),
            }],
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates config text; `file` names it in errors, and relative paths in the
    /// config are resolved against the file's folder.
    pub fn parse(text: &str, file: &Path) -> Result<Self, ConfigError> {
        let mut config: Config = toml::from_str(text).map_err(|e| ConfigError {
            file: file.to_path_buf(),
            problems: vec![parse_problem(text, &e)],
        })?;
        let base_dir = file
            .parent()
            .filter(|p| !p.as_os_str().is_empty() && file.exists())
            .map(Path::to_path_buf);
        if let Some(dir) = base_dir {
            config.resolve_paths(&dir);
        }
        let problems = config.validate();
        if problems.is_empty() {
            Ok(config)
        } else {
            Err(ConfigError {
                file: file.to_path_buf(),
                problems,
            })
        }
    }

    /// Every cross-field problem, each with its key. Empty when the config can be used.
    pub fn validate(&self) -> Vec<Problem> {
        let mut p = Problems::default();
        match &self.camera {
            CameraConfig::Sim(c) => p.from_result("camera", c.validate().map_err(|e| e.to_string())),
            CameraConfig::Scenes(c) => {
                p.check(
                    c.fps.is_none_or(|f| f.is_finite() && f > 0.0),
                    "camera.fps",
                    || format!("{:?} must be a finite number > 0", c.fps),
                );
            }
            CameraConfig::Bag(c) => p.from_result("camera.pace", c.pace.validate()),
        }
        match &self.detector {
            DetectorConfig::ModelFree(c) => {
                p.from_result("detector", c.validate().map_err(|e| e.to_string()))
            }
            DetectorConfig::MaskFile(_) => {}
            DetectorConfig::Onnx(c) => {
                if let Err(messages) = c.validate("detector") {
                    for m in messages {
                        p.push("detector", m);
                    }
                }
            }
        }
        self.localization.validate(&mut p, "localization");
        if let Err(e) = self.hand_eye.base_from_camera.base_from_camera() {
            p.push("hand_eye.base_from_camera", e);
        }
        validate_grasp(&self.grasp, &mut p, "grasp");
        if let Some(robot) = &self.robot {
            for problem in robot.problems() {
                p.push(format!("robot.{}", problem.key), problem.message);
            }
        }
        for problem in self.safety.problems() {
            match problem {
                pickcell_ur::arm::ArmError::Config { key, reason } => p.push(format!("safety.{key}"), reason),
                other => p.push("safety", other.to_string()),
            }
        }
        p.into_vec()
    }

    /// Makes relative file paths in the config relative to `dir` (the config file's folder).
    fn resolve_paths(&mut self, dir: &Path) {
        let fix = |path: &mut PathBuf| {
            if path.is_relative() {
                *path = dir.join(&*path);
            }
        };
        match &mut self.camera {
            CameraConfig::Sim(_) => {}
            CameraConfig::Scenes(c) => fix(&mut c.path),
            CameraConfig::Bag(c) => fix(&mut c.path),
        }
        match &mut self.detector {
            DetectorConfig::Onnx(c) => {
                fix(&mut c.model);
                if let Some(rt) = &mut c.runtime_path {
                    fix(rt);
                }
            }
            DetectorConfig::MaskFile(crate::perception::mask_file::MaskFileConfig {
                label_path: Some(path),
            }) => fix(path),
            _ => {}
        }
    }
}

fn validate_grasp(g: &GraspConfig, p: &mut Problems, key: &str) {
    p.positive(&format!("{key}.max_opening_m"), g.max_opening_m);
    p.non_negative(&format!("{key}.opening_margin_m"), g.opening_margin_m);
    p.non_negative(&format!("{key}.depth_m"), g.depth_m);
    p.non_negative(&format!("{key}.approach_distance_m"), g.approach_distance_m);
    for i in 0..3 {
        let (lo, hi) = (g.workspace.min_m[i], g.workspace.max_m[i]);
        p.check(
            lo.is_finite() && hi.is_finite() && lo < hi,
            &format!("{key}.workspace"),
            || {
                format!(
                    "axis {}: min_m {lo} must be finite and below max_m {hi}",
                    ["x", "y", "z"][i]
                )
            },
        );
    }
}

/// Turns a TOML error into a problem whose key is the line and column (and the key text there).
fn parse_problem(text: &str, e: &toml::de::Error) -> Problem {
    let message = e.message().to_string();
    let key = match e.span() {
        Some(span) => {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            let snippet = text
                .get(span.clone())
                .unwrap_or("")
                .lines()
                .next()
                .unwrap_or("")
                .trim();
            if snippet.is_empty() {
                format!("line {line}")
            } else {
                format!("line {line} `{snippet}`")
            }
        }
        None => "<toml>".into(),
    };
    Problem { key, message }
}
