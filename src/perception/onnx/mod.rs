//! Instance segmentation through ONNX Runtime: [`OnnxDetector`] runs YOLOv8/YOLO11-seg,
//! detection-only YOLOv8 and YOLACT / YOLACT-Edge models exported to ONNX, behind the
//! [`Detector`] trait.
//!
//! - [`config`]: [`OnnxConfig`] (serde, validated).
//! - [`runtime`]: finding and loading `libonnxruntime` (`ort` with `load-dynamic`), sessions and
//!   execution providers.
//! - [`letterbox`]: preprocessing and the exact frame ↔ input map.
//! - [`yolo`], [`yolact`], [`nms`], [`masks`], [`pipeline`]: pure decoding, tested on known
//!   tensors without the runtime.
//! - [`labels`]: COCO-80, TACO, name files, ultralytics metadata.
//! - [`thread`]: the inference thread that owns a detector, newest frame wins.
//!
//! Start-up: the model's input size comes from its input shape, else its metadata (`imgsz`),
//! else `input_size_px`; a warm-up run on a blank input both pays the first-run cost and gives
//! the concrete output shapes from which the layout is recognised; class names come from the
//! config's `labels`, else the metadata's `names`, else TACO-28, and their count must match the
//! model's.

pub mod config;
pub mod labels;
pub mod letterbox;
pub mod masks;
pub mod nms;
pub mod pipeline;
pub mod runtime;
pub mod thread;
pub mod yolact;
pub mod yolo;

use std::time::{Duration, Instant};

use ort::session::Session;
use ort::value::TensorRef;
use pickcell_camera::{ColorImage, Frame};

use crate::perception::{Detection, Detector, PerceptionError};

pub use config::{ExecutionProviderConfig, LabelsConfig, LayoutChoice, OnnxConfig, TacoLevel, YolactPriors};
pub use letterbox::{InputTransform, Normalization, ResizeMode};
pub use pipeline::{ModelLayout, PostParams, TensorView};
pub use thread::{InferenceResult, InferenceThread};

/// What the model's metadata says (ultralytics keys), when present.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ModelMetadata {
    /// `names`: class names.
    pub names: Option<Vec<String>>,
    /// `imgsz` as `[width, height]`.
    pub imgsz: Option<[u32; 2]>,
    /// `stride`.
    pub stride: Option<u32>,
    /// `task` (`segment`, `detect`, ...).
    pub task: Option<String>,
}

/// Time spent in each stage of the last frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Letterbox, normalisation, tensor layout.
    pub preprocess: Duration,
    /// `Session::run`.
    pub inference: Duration,
    /// Decoding, NMS, masks.
    pub postprocess: Duration,
}

/// One output tensor copied out of the runtime (for benchmarks and tools).
#[derive(Debug, Clone, PartialEq)]
pub struct RawTensor {
    /// Output name.
    pub name: String,
    /// Dimensions.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f32>,
}

impl RawTensor {
    /// A borrowed view for [`pipeline::postprocess`].
    pub fn view(&self) -> TensorView<'_> {
        TensorView {
            shape: &self.shape,
            data: &self.data,
        }
    }
}

/// A detector running an ONNX model. Owns its session; one thread calls it (see [`thread`]).
pub struct OnnxDetector {
    name: String,
    session: Session,
    input_name: String,
    output_names: Vec<String>,
    input_width: u32,
    input_height: u32,
    layout: ModelLayout,
    labels: Vec<String>,
    metadata: ModelMetadata,
    resize: ResizeMode,
    norm: Normalization,
    pad_value: u8,
    params: PostParams,
    input: Vec<f32>,
    /// YOLACT priors made from `yolact_priors`, appended to the outputs when decoding.
    generated_priors: Option<RawTensor>,
    /// The transform whose padding `input` holds (none after the warm-up's blank input).
    padded_for: Option<InputTransform>,
    last_times: StageTimes,
    provider: &'static str,
}

impl std::fmt::Debug for OnnxDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxDetector")
            .field("name", &self.name)
            .field("input", &(self.input_width, self.input_height))
            .field("layout", &self.layout.kind())
            .field("classes", &self.labels.len())
            .field("provider", &self.provider)
            .finish_non_exhaustive()
    }
}

fn startup(model: &std::path::Path, what: impl std::fmt::Display) -> PerceptionError {
    PerceptionError::Startup(format!("{}: {what}", model.display()))
}

impl OnnxDetector {
    /// Loads the runtime and the model, warms up, recognises the layout and checks the labels.
    /// Every failure is an error naming the file or key; nothing here panics on bad input.
    pub fn new(cfg: &OnnxConfig) -> Result<Self, PerceptionError> {
        cfg.validate("onnx")
            .map_err(|p| PerceptionError::Startup(format!("invalid config: {}", p.join("; "))))?;
        if !cfg.model.is_file() {
            return Err(PerceptionError::File {
                path: cfg.model.clone(),
                what: "the model file does not exist".into(),
            });
        }
        let source = runtime::find_runtime(cfg.runtime_path.as_deref())?;
        let env = runtime::environment(&source)?;
        let mut session = runtime::build_session(&env, cfg)?;
        let model = &cfg.model;

        let metadata = read_metadata(&session).map_err(|e| startup(model, e))?;
        let [input] = session.inputs() else {
            return Err(startup(
                model,
                format!(
                    "the model has {} inputs; expected one image input",
                    session.inputs().len()
                ),
            ));
        };
        let input_name = input.name().to_string();
        let dims: Vec<i64> = match input.dtype() {
            ort::value::ValueType::Tensor {
                ty: ort::value::TensorElementType::Float32,
                shape,
                ..
            } => shape.iter().copied().collect(),
            other => {
                return Err(startup(
                    model,
                    format!("input {input_name} is {other}, expected a float32 tensor"),
                ));
            }
        };
        if dims.len() != 4 || (dims[0] > 1) || (dims[1] != 3 && dims[1] != -1) {
            return Err(startup(
                model,
                format!("input {input_name} has shape {dims:?}; expected [1, 3, H, W]"),
            ));
        }
        let from_shape = (dims[2] > 0 && dims[3] > 0).then_some([dims[3] as u32, dims[2] as u32]);
        let [input_width, input_height] = match (from_shape, metadata.imgsz, cfg.input_size_px) {
            (Some(s), _, Some(c)) if s != c => {
                return Err(startup(
                    model,
                    format!("input_size_px {c:?} but the model's input is fixed at {s:?} (width, height)"),
                ));
            }
            (Some(s), _, _) => s,
            (None, _, Some(c)) => c,
            (None, Some(m), None) => m,
            (None, None, None) => {
                return Err(startup(
                    model,
                    format!(
                        "input {input_name} has dynamic size {dims:?} and no imgsz metadata; set input_size_px"
                    ),
                ));
            }
        };
        if !(1..=8192).contains(&input_width) || !(1..=8192).contains(&input_height) {
            return Err(startup(
                model,
                format!("input size {input_width}x{input_height} is not in 1..=8192"),
            ));
        }
        if let Some(stride) = metadata.stride.filter(|s| *s > 0)
            && from_shape.is_none()
            && (input_width % stride != 0 || input_height % stride != 0)
        {
            return Err(startup(
                model,
                format!(
                    "input size {input_width}x{input_height} is not a multiple of the model's stride {stride}"
                ),
            ));
        }
        let output_names: Vec<String> = session.outputs().iter().map(|o| o.name().to_string()).collect();

        // Warm-up on a blank input; the first run also gives the concrete output shapes.
        let mut input = vec![0.0f32; 3 * input_width as usize * input_height as usize];
        let mut shapes = Vec::new();
        for _ in 0..cfg.warmup_runs.max(1) {
            let view = TensorRef::from_array_view((
                [1usize, 3, input_height as usize, input_width as usize],
                input.as_slice(),
            ))
            .map_err(|e| startup(model, format!("input tensor: {e}")))?;
            let outputs = session
                .run(ort::inputs![input_name.as_str() => view])
                .map_err(|e| startup(model, format!("warm-up run failed: {e}")))?;
            shapes = Vec::with_capacity(output_names.len());
            for n in &output_names {
                match outputs.get(n.as_str()).map(|v| v.try_extract_tensor::<f32>()) {
                    Some(Ok((s, _))) => {
                        shapes.push((n.clone(), s.iter().map(|&d| d.max(0) as usize).collect()))
                    }
                    Some(Err(e)) => {
                        return Err(startup(model, format!("output {n} is not a float32 tensor: {e}")));
                    }
                    None => {
                        return Err(startup(
                            model,
                            format!("output {n} missing after the warm-up run"),
                        ));
                    }
                }
            }
        }
        // YOLACT exports without priors: generate them from the config, as an extra "output".
        let has_priors = output_names
            .iter()
            .any(|n| n.to_ascii_lowercase().contains("prior"));
        let generated_priors = match &cfg.yolact_priors {
            Some(p) if !has_priors && (output_names.len() >= 4 || cfg.layout == LayoutChoice::Yolact) => {
                let data = yolact::make_priors(p);
                let prior = RawTensor {
                    name: "priors (generated from yolact_priors)".into(),
                    shape: vec![data.len() / 4, 4],
                    data,
                };
                shapes.push((prior.name.clone(), prior.shape.clone()));
                Some(prior)
            }
            _ => None,
        };
        let layout = pipeline::detect_layout(&shapes, cfg.layout).map_err(|e| startup(model, e))?;

        let labels = match (&cfg.labels, &metadata.names) {
            (Some(l), _) => labels::load_labels(l)?,
            (None, Some(names)) => names.clone(),
            (None, None) => labels::load_labels(&config::default_labels())?,
        };
        if labels.len() != layout.num_classes() {
            let origin = match (&cfg.labels, &metadata.names) {
                (Some(_), _) => "the configured labels",
                (None, Some(_)) => "the model's names metadata",
                (None, None) => {
                    "the default TACO-28 labels (set labels = { kind = \"coco80\" } or another list)"
                }
            };
            return Err(startup(
                model,
                format!(
                    "{} class names from {origin}, but the model ({}) has {} classes",
                    labels.len(),
                    layout.kind(),
                    layout.num_classes()
                ),
            ));
        }
        let yolact = matches!(layout, ModelLayout::Yolact { .. });
        let resize = cfg.resize.unwrap_or(if yolact {
            ResizeMode::Stretch
        } else {
            ResizeMode::Letterbox
        });
        let base = if yolact {
            Normalization::IMAGENET
        } else {
            Normalization::UNIT
        };
        let norm = Normalization {
            mean_rgb: cfg.mean_rgb.unwrap_or(base.mean_rgb),
            std_rgb: cfg.std_rgb.unwrap_or(base.std_rgb),
        };
        input.fill(0.0);
        let stem = model
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        tracing::info!(
            model = %model.display(),
            layout = layout.kind(),
            classes = labels.len(),
            input_width,
            input_height,
            provider = cfg.execution_provider.kind(),
            "ONNX detector ready"
        );
        Ok(Self {
            name: format!("onnx:{stem}"),
            session,
            input_name,
            output_names,
            input_width,
            input_height,
            layout,
            labels,
            metadata,
            resize,
            norm,
            pad_value: cfg.pad_value,
            params: PostParams {
                conf_threshold: cfg.confidence_threshold,
                iou_threshold: cfg.iou_threshold,
                max_detections: cfg.max_detections,
                mask_threshold: cfg.mask_threshold,
                top_k: cfg.yolact_top_k,
                variances: cfg.yolact_variances,
            },
            input,
            generated_priors,
            padded_for: None,
            last_times: StageTimes::default(),
            provider: cfg.execution_provider.kind(),
        })
    }

    /// The class names, by class id.
    pub fn labels(&self) -> &[String] {
        &self.labels
    }

    /// The recognised output layout.
    pub fn layout(&self) -> &ModelLayout {
        &self.layout
    }

    /// The model's metadata (ultralytics keys).
    pub fn metadata(&self) -> &ModelMetadata {
        &self.metadata
    }

    /// Model input `(width, height)` in pixels.
    pub fn input_size(&self) -> (u32, u32) {
        (self.input_width, self.input_height)
    }

    /// Time spent in each stage of the last frame.
    pub fn last_times(&self) -> StageTimes {
        self.last_times
    }

    /// The post-processing parameters in use.
    pub fn params(&self) -> &PostParams {
        &self.params
    }

    /// Fills the input tensor from an RGB8 image and returns the frame → input map.
    pub fn preprocess(&mut self, image: &ColorImage) -> Result<InputTransform, String> {
        if image.width == 0 || image.height == 0 {
            return Err(format!("image is {}x{}", image.width, image.height));
        }
        let t = InputTransform::new(
            self.resize,
            image.width,
            image.height,
            self.input_width,
            self.input_height,
        );
        // The padding depends only on the transform: fill it when the frame size changes.
        let pad = (self.padded_for != Some(t)).then_some(self.pad_value);
        letterbox::preprocess_rgb8_with(&image.data, &t, pad, &self.norm, &mut self.input)?;
        self.padded_for = Some(t);
        Ok(t)
    }

    /// The input tensor as last filled by [`OnnxDetector::preprocess`] (`[1, 3, H, W]`).
    pub fn input_tensor(&self) -> &[f32] {
        &self.input
    }

    /// Runs the model on the current input (as [`OnnxDetector::preprocess`] left it) and
    /// copies the outputs out, in the session's output order.
    pub fn infer_raw(&mut self) -> Result<Vec<RawTensor>, PerceptionError> {
        let view = TensorRef::from_array_view((
            [1usize, 3, self.input_height as usize, self.input_width as usize],
            self.input.as_slice(),
        ))
        .map_err(|e| PerceptionError::Inference(format!("input tensor: {e}")))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => view])
            .map_err(|e| PerceptionError::Inference(e.to_string()))?;
        self.output_names
            .iter()
            .map(|name| {
                let value = outputs
                    .get(name.as_str())
                    .ok_or_else(|| PerceptionError::Inference(format!("output {name} missing")))?;
                let (shape, data) = value
                    .try_extract_tensor::<f32>()
                    .map_err(|e| PerceptionError::Inference(format!("output {name}: {e}")))?;
                Ok(RawTensor {
                    name: name.clone(),
                    shape: shape.iter().map(|&d| d.max(0) as usize).collect(),
                    data: data.to_vec(),
                })
            })
            .collect()
    }

    /// Post-processes outputs (from [`OnnxDetector::infer_raw`] or made up) for a frame that
    /// `t` mapped into the input.
    pub fn postprocess(
        &self,
        outputs: &[RawTensor],
        t: &InputTransform,
    ) -> Result<Vec<Detection>, PerceptionError> {
        let views: Vec<TensorView<'_>> = outputs
            .iter()
            .chain(self.generated_priors.as_ref())
            .map(RawTensor::view)
            .collect();
        pipeline::postprocess(&self.layout, &views, t, &self.params, &self.labels)
            .map_err(PerceptionError::Inference)
    }

    /// Runs the model on the current input and post-processes the outputs with `t`; `seq`
    /// only labels errors. Records stage times.
    fn run_and_decode(&mut self, t: &InputTransform, seq: u64) -> Result<Vec<Detection>, PerceptionError> {
        let t_run = Instant::now();
        let view = TensorRef::from_array_view((
            [1usize, 3, self.input_height as usize, self.input_width as usize],
            self.input.as_slice(),
        ))
        .map_err(|e| PerceptionError::Inference(format!("frame {seq}: input tensor: {e}")))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => view])
            .map_err(|e| PerceptionError::Inference(format!("frame {seq}: {e}")))?;
        let t_post = Instant::now();
        let mut shapes: Vec<Vec<usize>> = Vec::with_capacity(self.output_names.len());
        let mut datas: Vec<&[f32]> = Vec::with_capacity(self.output_names.len());
        for name in &self.output_names {
            let value = outputs
                .get(name.as_str())
                .ok_or_else(|| PerceptionError::Inference(format!("frame {seq}: output {name} missing")))?;
            let (shape, data) = value
                .try_extract_tensor::<f32>()
                .map_err(|e| PerceptionError::Inference(format!("frame {seq}: output {name}: {e}")))?;
            shapes.push(shape.iter().map(|&d| d.max(0) as usize).collect());
            datas.push(data);
        }
        let views: Vec<TensorView<'_>> = shapes
            .iter()
            .zip(&datas)
            .map(|(shape, data)| TensorView { shape, data })
            .chain(self.generated_priors.as_ref().map(RawTensor::view))
            .collect();
        let result = pipeline::postprocess(&self.layout, &views, t, &self.params, &self.labels)
            .map_err(|e| PerceptionError::Inference(format!("frame {seq}: {e}")));
        let end = Instant::now();
        self.last_times.inference = t_post - t_run;
        self.last_times.postprocess = end - t_post;
        result
    }

    /// Detects instances in an RGB8 image. Boxes and masks are in the image's pixels.
    pub fn detect_image(&mut self, image: &ColorImage, seq: u64) -> Result<Vec<Detection>, PerceptionError> {
        let n = image.width as usize * image.height as usize;
        if image.data.len() != n * 3 || n == 0 {
            return Err(PerceptionError::BadFrame {
                seq,
                what: format!(
                    "colour image {}x{} has {} bytes; expected {} (RGB8, 3 channels)",
                    image.width,
                    image.height,
                    image.data.len(),
                    n * 3
                ),
            });
        }
        let t0 = Instant::now();
        let t = self
            .preprocess(image)
            .map_err(|what| PerceptionError::BadFrame { seq, what })?;
        self.last_times.preprocess = t0.elapsed();
        self.run_and_decode(&t, seq)
    }
}

impl Detector for OnnxDetector {
    fn name(&self) -> &str {
        &self.name
    }

    fn detect(&mut self, frame: &Frame) -> Result<Vec<Detection>, PerceptionError> {
        self.detect_image(&frame.color, frame.seq)
    }
}

fn read_metadata(session: &Session) -> Result<ModelMetadata, String> {
    let meta = session.metadata().map_err(|e| format!("model metadata: {e}"))?;
    let mut out = ModelMetadata::default();
    if let Some(names) = meta.custom("names") {
        out.names = Some(labels::parse_ultralytics_names(&names).map_err(|e| format!("metadata {e}"))?);
    }
    if let Some(imgsz) = meta.custom("imgsz") {
        out.imgsz = Some(labels::parse_ultralytics_imgsz(&imgsz).map_err(|e| format!("metadata {e}"))?);
    }
    if let Some(stride) = meta.custom("stride") {
        out.stride = Some(
            stride
                .trim()
                .parse()
                .map_err(|_| format!("metadata stride {stride:?} is not an integer"))?,
        );
    }
    out.task = meta.custom("task");
    Ok(out)
}
