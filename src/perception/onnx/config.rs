//! Typed configuration of the ONNX detector ([`OnnxConfig`]) and its validation.
//!
//! Every field has a default except `model`; [`OnnxConfig::validate`] reports every problem at
//! once, each naming its key (`onnx.confidence_threshold`, ...), so the daemon can refuse to start
//! with one complete message.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::letterbox::ResizeMode;

/// Configuration of [`OnnxDetector`](super::OnnxDetector).
///
/// ```toml
/// model = "models/yolov8n-seg-taco.onnx"
/// runtime_path = ".ort/libonnxruntime.so.1.31.1"   # optional
/// intra_threads = 2
/// confidence_threshold = 0.35
/// labels = { kind = "taco_tsv", path = "../shared/data/taco/categories.tsv", level = "supercategory" }
/// execution_provider = { kind = "cpu" }
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnnxConfig {
    /// The `.onnx` model file.
    pub model: PathBuf,
    /// The ONNX Runtime shared library (`libonnxruntime.so.1.31.1`). When unset, `ORT_DYLIB_PATH`
    /// is used, then `.ort/` in the current directory, beside the executable and in the workspace.
    #[serde(default)]
    pub runtime_path: Option<PathBuf>,
    /// Which execution provider runs the model.
    #[serde(default)]
    pub execution_provider: ExecutionProviderConfig,
    /// Threads ONNX Runtime uses inside one operator (intra-op); 0 lets the runtime choose.
    #[serde(default = "default_intra_threads")]
    pub intra_threads: usize,
    /// How to read the model's outputs; `auto` recognises the layout from the output shapes.
    #[serde(default)]
    pub layout: LayoutChoice,
    /// Class names. When unset, the model's metadata (`names`, as ultralytics writes it) is used,
    /// else the TACO-28 litter classes from `../shared/data/taco/categories.tsv`. When set, it
    /// overrides the metadata; its length must match the model's class count either way.
    #[serde(default)]
    pub labels: Option<LabelsConfig>,
    /// Model input size `[width, height]` in pixels, for models whose input shape is dynamic and
    /// whose metadata has no `imgsz`.
    #[serde(default)]
    pub input_size_px: Option<[u32; 2]>,
    /// How the frame is fitted into the input; default: letterbox for YOLO, stretch for YOLACT.
    #[serde(default)]
    pub resize: Option<ResizeMode>,
    /// Per-channel mean subtracted from the 0..255 R, G, B values; default 0 for YOLO,
    /// ImageNet's `[123.68, 116.78, 103.94]` for YOLACT.
    #[serde(default)]
    pub mean_rgb: Option<[f32; 3]>,
    /// Per-channel divisor applied after the mean; default 255 for YOLO (0..1 input),
    /// ImageNet's `[58.40, 57.12, 57.38]` for YOLACT.
    #[serde(default)]
    pub std_rgb: Option<[f32; 3]>,
    /// Grey level (0..255) of the letterbox padding.
    #[serde(default = "default_pad_value")]
    pub pad_value: u8,
    /// Candidates whose best class score is at or below this are dropped (0..1).
    #[serde(default = "default_confidence")]
    pub confidence_threshold: f32,
    /// Non-maximum suppression: a box whose IoU with a better box of the same class exceeds this
    /// is dropped (0..1).
    #[serde(default = "default_iou")]
    pub iou_threshold: f32,
    /// At most this many detections per frame, best first.
    #[serde(default = "default_max_detections")]
    pub max_detections: usize,
    /// YOLACT Fast NMS: at most this many candidates per class enter the IoU matrix.
    #[serde(default = "default_top_k")]
    pub yolact_top_k: usize,
    /// YOLACT box variances `[centre, size]` used to decode `loc` against the priors.
    #[serde(default = "default_variances")]
    pub yolact_variances: [f32; 2],
    /// YOLACT priors to generate, for exports that output neither `priors` nor decoded boxes
    /// (the priors depend on the training config; see [`YolactPriors`]).
    #[serde(default)]
    pub yolact_priors: Option<YolactPriors>,
    /// A mask pixel is set when the mask probability there exceeds this (0..1).
    #[serde(default = "default_mask_threshold")]
    pub mask_threshold: f32,
    /// Inference runs on a blank input at start-up so the first real frame is not slow.
    #[serde(default = "default_warmup")]
    pub warmup_runs: u32,
}

fn default_intra_threads() -> usize {
    2
}
fn default_pad_value() -> u8 {
    114
}
fn default_confidence() -> f32 {
    0.25
}
fn default_iou() -> f32 {
    0.45
}
fn default_max_detections() -> usize {
    100
}
fn default_top_k() -> usize {
    200
}
fn default_variances() -> [f32; 2] {
    [0.1, 0.2]
}
fn default_mask_threshold() -> f32 {
    0.5
}
fn default_warmup() -> u32 {
    1
}

impl OnnxConfig {
    /// A configuration with every default and the given model file.
    pub fn new(model: impl Into<PathBuf>) -> Self {
        Self {
            model: model.into(),
            runtime_path: None,
            execution_provider: ExecutionProviderConfig::default(),
            intra_threads: default_intra_threads(),
            layout: LayoutChoice::default(),
            labels: None,
            input_size_px: None,
            resize: None,
            mean_rgb: None,
            std_rgb: None,
            pad_value: default_pad_value(),
            confidence_threshold: default_confidence(),
            iou_threshold: default_iou(),
            max_detections: default_max_detections(),
            yolact_top_k: default_top_k(),
            yolact_variances: default_variances(),
            yolact_priors: None,
            mask_threshold: default_mask_threshold(),
            warmup_runs: default_warmup(),
        }
    }

    /// Checks every cross-field rule and reports all problems, each naming its key under
    /// `prefix` (for instance `"onnx"` gives `onnx.iou_threshold`). Files are not opened here.
    pub fn validate(&self, prefix: &str) -> Result<(), Vec<String>> {
        let key = |k: &str| {
            if prefix.is_empty() {
                k.to_string()
            } else {
                format!("{prefix}.{k}")
            }
        };
        let mut problems = Vec::new();
        if self.model.as_os_str().is_empty() {
            problems.push(format!("{}: the model path is empty", key("model")));
        }
        for (name, value) in [
            ("confidence_threshold", self.confidence_threshold),
            ("iou_threshold", self.iou_threshold),
        ] {
            if !(0.0..=1.0).contains(&value) {
                problems.push(format!("{}: {value} is not in 0..=1", key(name)));
            }
        }
        if !(self.mask_threshold > 0.0 && self.mask_threshold < 1.0) {
            problems.push(format!(
                "{}: {} is not strictly between 0 and 1",
                key("mask_threshold"),
                self.mask_threshold
            ));
        }
        if self.max_detections == 0 {
            problems.push(format!("{}: must be at least 1", key("max_detections")));
        }
        if self.yolact_top_k == 0 {
            problems.push(format!("{}: must be at least 1", key("yolact_top_k")));
        }
        if self.yolact_variances.iter().any(|v| !v.is_finite() || *v <= 0.0) {
            problems.push(format!(
                "{}: {:?} must be finite and positive",
                key("yolact_variances"),
                self.yolact_variances
            ));
        }
        if let Some(p) = &self.yolact_priors {
            if p.feature_sizes.is_empty() || p.feature_sizes.len() != p.scales_px.len() {
                problems.push(format!(
                    "{}: {} feature sizes but {} scales (one scale per level)",
                    key("yolact_priors"),
                    p.feature_sizes.len(),
                    p.scales_px.len()
                ));
            }
            if p.feature_sizes.iter().flatten().any(|n| *n == 0)
                || p.aspect_ratios.is_empty()
                || p.aspect_ratios
                    .iter()
                    .chain(&p.scales_px)
                    .any(|v| !v.is_finite() || *v <= 0.0)
                || !(p.max_size_px.is_finite() && p.max_size_px > 0.0)
            {
                problems.push(format!(
                    "{}: sizes, scales, aspect ratios and max_size_px must be positive",
                    key("yolact_priors")
                ));
            }
        }
        if let Some([w, h]) = self.input_size_px
            && (w == 0 || h == 0 || w > 8192 || h > 8192)
        {
            problems.push(format!("{}: {w}x{h} is not in 1..=8192", key("input_size_px")));
        }
        if let Some(mean) = self.mean_rgb
            && mean.iter().any(|m| !m.is_finite())
        {
            problems.push(format!("{}: {mean:?} is not finite", key("mean_rgb")));
        }
        if let Some(std) = self.std_rgb
            && std.iter().any(|s| !s.is_finite() || *s <= 0.0)
        {
            problems.push(format!("{}: {std:?} must be finite and positive", key("std_rgb")));
        }
        if self.intra_threads > 1024 {
            problems.push(format!(
                "{}: {} threads is absurd",
                key("intra_threads"),
                self.intra_threads
            ));
        }
        match &self.labels {
            Some(LabelsConfig::List { names }) if names.is_empty() => {
                problems.push(format!("{}: the name list is empty", key("labels.names")));
            }
            Some(LabelsConfig::TacoTsv { path, .. } | LabelsConfig::File { path })
                if path.as_os_str().is_empty() =>
            {
                problems.push(format!("{}: the path is empty", key("labels.path")));
            }
            _ => {}
        }
        if let ExecutionProviderConfig::TensorRt { engine_cache_dir, .. } = &self.execution_provider
            && engine_cache_dir.as_os_str().is_empty()
        {
            problems.push(format!(
                "{}: the engine cache folder is empty",
                key("execution_provider.engine_cache_dir")
            ));
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(problems)
        }
    }
}

/// How YOLACT lays out its priors (YOLACT's `make_priors`): for each prediction level with
/// feature map `[height, width]` and scale `s` pixels, at each cell `(i, j)` (row-major) and each
/// aspect ratio `a`: centre `((i + 0.5) / width, (j + 0.5) / height)`, width `s √a / max_size`,
/// height `s / √a / max_size` (or the width again with `square_anchors`). The defaults are
/// YOLACT's 550 base config: 19248 priors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct YolactPriors {
    /// The training input size the scales are relative to (pixels).
    #[serde(default = "default_max_size")]
    pub max_size_px: f32,
    /// `[height, width]` of each level's feature map.
    #[serde(default = "default_feature_sizes")]
    pub feature_sizes: Vec<[usize; 2]>,
    /// One anchor scale per level, in pixels of `max_size_px`.
    #[serde(default = "default_scales")]
    pub scales_px: Vec<f32>,
    /// Aspect ratios at every level.
    #[serde(default = "default_aspect_ratios")]
    pub aspect_ratios: Vec<f32>,
    /// Height equals width (YOLACT's `use_square_anchors`).
    #[serde(default = "default_true")]
    pub square_anchors: bool,
}

fn default_max_size() -> f32 {
    550.0
}
fn default_feature_sizes() -> Vec<[usize; 2]> {
    vec![[69, 69], [35, 35], [18, 18], [9, 9], [5, 5]]
}
fn default_scales() -> Vec<f32> {
    vec![24.0, 48.0, 96.0, 192.0, 384.0]
}
fn default_aspect_ratios() -> Vec<f32> {
    vec![1.0, 0.5, 2.0]
}
fn default_true() -> bool {
    true
}

impl Default for YolactPriors {
    fn default() -> Self {
        Self {
            max_size_px: default_max_size(),
            feature_sizes: default_feature_sizes(),
            scales_px: default_scales(),
            aspect_ratios: default_aspect_ratios(),
            square_anchors: true,
        }
    }
}

/// Which execution provider runs the model (`kind = "cpu" | "cuda" | "tensorrt"`).
///
/// CUDA and TensorRT need a runtime built with them (the `onnxruntime-gpu` wheel); asking for one
/// the loaded runtime lacks is an error at start-up, never a silent fall-back to the CPU.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ExecutionProviderConfig {
    /// The CPU provider (always present).
    #[default]
    Cpu,
    /// NVIDIA CUDA.
    Cuda {
        /// GPU index.
        #[serde(default)]
        device_id: i32,
    },
    /// NVIDIA TensorRT, with CUDA behind it for the nodes TensorRT does not take.
    #[serde(rename = "tensorrt")]
    TensorRt {
        /// GPU index.
        #[serde(default)]
        device_id: i32,
        /// Where built engines are cached, so start-up pays for the engine build once.
        engine_cache_dir: PathBuf,
        /// Build FP16 engines.
        #[serde(default)]
        fp16: bool,
    },
}

impl ExecutionProviderConfig {
    /// `cpu`, `cuda` or `tensorrt`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Cpu => "cpu",
            Self::Cuda { .. } => "cuda",
            Self::TensorRt { .. } => "tensorrt",
        }
    }
}

/// How the model's outputs are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LayoutChoice {
    /// Recognise the layout from the output names and shapes.
    #[default]
    Auto,
    /// YOLOv8/YOLO11-seg: `output0` [1, 4+nc+nm, N], `output1` [1, nm, H/4, W/4].
    YoloSeg,
    /// Detection-only YOLOv8: `output0` [1, 4+nc, N].
    YoloDet,
    /// YOLACT / YOLACT-Edge: loc, conf, mask coefficients, priors, proto.
    Yolact,
}

/// Where the class names come from (`kind = "coco80" | "taco_tsv" | "file" | "list"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum LabelsConfig {
    /// COCO's 80 class names in the usual order (0 person ... 41 cup ... 45 bowl ... 79 toothbrush).
    Coco80,
    /// TACO's `categories.tsv` (`id`, `supercategory`, `name`).
    TacoTsv {
        /// The TSV file.
        path: PathBuf,
        /// `supercategory` gives TACO-28 (first-seen order), `category` the 60 names.
        #[serde(default)]
        level: TacoLevel,
    },
    /// A text file with one name per line (blank lines and `#` comments skipped).
    File {
        /// The file.
        path: PathBuf,
    },
    /// Names given inline.
    List {
        /// The names, in class-index order.
        names: Vec<String>,
    },
}

impl LabelsConfig {
    /// Reads a command-line label choice: `coco80`; `taco28` (or `taco`) and `taco60` for the
    /// shared TACO list at `../shared/data/taco/categories.tsv`; a path ending in `.tsv` is a
    /// TACO-format file (supercategories); any other text is a file of one name per line.
    pub fn from_cli(text: &str) -> Self {
        match text {
            "coco80" | "coco" => Self::Coco80,
            "taco28" | "taco" => default_labels(),
            "taco60" => Self::TacoTsv {
                path: PathBuf::from("../shared/data/taco/categories.tsv"),
                level: TacoLevel::Category,
            },
            path if path.ends_with(".tsv") => Self::TacoTsv {
                path: PathBuf::from(path),
                level: TacoLevel::Supercategory,
            },
            path => Self::File {
                path: PathBuf::from(path),
            },
        }
    }
}

/// Which column of TACO's `categories.tsv` names the classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TacoLevel {
    /// The 28 supercategories (TACO-28), in order of first appearance.
    #[default]
    Supercategory,
    /// The 60 categories, by id.
    Category,
}

/// The default label set for litter models: TACO-28 from the shared data folder.
pub fn default_labels() -> LabelsConfig {
    LabelsConfig::TacoTsv {
        path: PathBuf::from("../shared/data/taco/categories.tsv"),
        level: TacoLevel::Supercategory,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_full_toml_and_rejects_unknown_keys() {
        let text = r#"
            model = "m.onnx"
            intra_threads = 4
            confidence_threshold = 0.4
            labels = { kind = "taco_tsv", path = "c.tsv", level = "category" }
            execution_provider = { kind = "tensorrt", engine_cache_dir = "/tmp/trt", fp16 = true }
        "#;
        let cfg: OnnxConfig = toml::from_str(text).expect("valid config");
        assert_eq!(cfg.intra_threads, 4);
        assert_eq!(cfg.iou_threshold, 0.45);
        assert_eq!(
            cfg.labels,
            Some(LabelsConfig::TacoTsv {
                path: "c.tsv".into(),
                level: TacoLevel::Category
            })
        );
        assert_eq!(cfg.execution_provider.kind(), "tensorrt");
        assert!(cfg.validate("onnx").is_ok());

        let bad = "model = \"m.onnx\"\nconfidence_treshold = 0.3\n";
        let err = toml::from_str::<OnnxConfig>(bad).expect_err("typo must be refused");
        assert!(err.to_string().contains("confidence_treshold"), "{err}");
    }

    #[test]
    fn cli_label_choices() {
        assert_eq!(LabelsConfig::from_cli("coco80"), LabelsConfig::Coco80);
        assert_eq!(LabelsConfig::from_cli("taco28"), default_labels());
        assert!(matches!(
            LabelsConfig::from_cli("taco60"),
            LabelsConfig::TacoTsv {
                level: TacoLevel::Category,
                ..
            }
        ));
        assert_eq!(
            LabelsConfig::from_cli("my.tsv"),
            LabelsConfig::TacoTsv {
                path: "my.tsv".into(),
                level: TacoLevel::Supercategory
            }
        );
        assert_eq!(
            LabelsConfig::from_cli("names.txt"),
            LabelsConfig::File {
                path: "names.txt".into()
            }
        );
    }

    #[test]
    fn validate_reports_every_problem_with_its_key() {
        let mut cfg = OnnxConfig::new("m.onnx");
        cfg.confidence_threshold = 1.5;
        cfg.iou_threshold = -0.1;
        cfg.max_detections = 0;
        cfg.std_rgb = Some([1.0, 0.0, 1.0]);
        let problems = cfg.validate("onnx").expect_err("four problems");
        assert_eq!(problems.len(), 4, "{problems:?}");
        assert!(problems[0].starts_with("onnx.confidence_threshold"));
        assert!(problems[1].starts_with("onnx.iou_threshold"));
        assert!(problems.iter().any(|p| p.starts_with("onnx.std_rgb")));
    }
}
