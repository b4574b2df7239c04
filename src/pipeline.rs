//! Building the perception chain from config, and running one frame through it.
//!
//! [`build_camera`] and [`build_detector`] turn validated config sections into drivers;
//! [`Perception`] owns a detector and a [`Localizer`] and turns a [`Frame`] into detections and
//! a [`FrameReport`]. The daemon's inference thread and geometry pool (next round) hold the same
//! pieces; `pickcell locate` runs them in sequence.

use pickcell_camera::recorded::{BagCamera, ScenesCamera};
use pickcell_camera::sim::SimCamera;
use pickcell_camera::{Camera, CameraError, Frame};

use crate::config::{CameraConfig, Config, DetectorConfig};
use crate::localize::{FrameReport, Localizer};
use crate::perception::mask_file::MaskFileDetector;
use crate::perception::model_free::ModelFreeSegmenter;
use crate::perception::onnx::OnnxDetector;
use crate::perception::{Detection, Detector, PerceptionError};

/// Opens the configured camera.
pub fn build_camera(config: &CameraConfig) -> Result<Box<dyn Camera>, CameraError> {
    Ok(match config {
        CameraConfig::Sim(c) => Box::new(SimCamera::new(c)?),
        CameraConfig::Scenes(c) => Box::new(ScenesCamera::open(c)?),
        CameraConfig::Bag(c) => Box::new(BagCamera::open(c)?),
    })
}

/// Builds the configured detector. A detector that cannot start (missing model, missing
/// runtime) is an error here, before anything runs.
pub fn build_detector(config: &DetectorConfig) -> Result<Box<dyn Detector>, PerceptionError> {
    Ok(match config {
        DetectorConfig::ModelFree(c) => Box::new(ModelFreeSegmenter::new(c.clone())?),
        DetectorConfig::MaskFile(c) => Box::new(MaskFileDetector::from_config(c)?),
        DetectorConfig::Onnx(c) => Box::new(OnnxDetector::new(c)?),
    })
}

/// Errors of one frame's trip through perception: the frame is skipped and counted.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FrameError {
    /// The detector failed on the frame.
    #[error(transparent)]
    Detect(#[from] PerceptionError),
    /// The frame could not be localized (bad depth or intrinsics).
    #[error("localization: {0}")]
    Localize(#[from] crate::geometry::GeometryError),
    /// The frame itself is inconsistent.
    #[error("bad frame {seq}: {what}")]
    BadFrame {
        /// The frame's sequence number.
        seq: u64,
        /// What is wrong.
        what: String,
    },
}

/// A detector and a localizer: frame in, detections and their localization out.
pub struct Perception {
    detector: Box<dyn Detector>,
    localizer: Localizer,
}

impl std::fmt::Debug for Perception {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Perception")
            .field("detector", &self.detector.name())
            .field("localizer", &self.localizer)
            .finish()
    }
}

impl Perception {
    /// From a built detector and the validated config's localization, hand-eye and grasp sections.
    pub fn new(detector: Box<dyn Detector>, config: &Config) -> Result<Self, crate::config::ConfigError> {
        let base_from_camera = config
            .hand_eye
            .base_from_camera
            .base_from_camera()
            .map_err(|message| crate::config::ConfigError {
                file: crate::config::EMBEDDED_NAME.into(),
                problems: vec![crate::problems::Problem {
                    key: "hand_eye.base_from_camera".into(),
                    message,
                }],
            })?;
        Ok(Self {
            detector,
            localizer: Localizer::new(config.localization, base_from_camera, config.grasp),
        })
    }

    /// The detector's name.
    pub fn detector_name(&self) -> &str {
        self.detector.name()
    }

    /// The localizer.
    pub fn localizer(&self) -> &Localizer {
        &self.localizer
    }

    /// Detects and localizes one frame.
    pub fn process(&mut self, frame: &Frame) -> Result<(Vec<Detection>, FrameReport), FrameError> {
        frame
            .validate()
            .map_err(|what| FrameError::BadFrame { seq: frame.seq, what })?;
        let detections = self.detector.detect(frame)?;
        let report = self.localizer.localize(frame, &detections)?;
        Ok((detections, report))
    }
}
