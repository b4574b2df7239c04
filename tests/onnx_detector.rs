//! ONNX detector against ONNX Runtime: the generated models whose outputs are known (decoding
//! checked exactly), the COCO models on the real tabletop frames (scores as Python onnxruntime
//! gives them), and bad input. Needs libonnxruntime (`scripts/install_onnxruntime.sh`), the
//! shared folder (`PICKCELL_SHARED`), and Python with `onnx`, `onnxruntime`, `numpy`; each is
//! skipped plainly when absent and fails the run under CI.

/// Finding the runtime, the shared models, the generated test models and Python onnxruntime;
/// each skips plainly when absent and fails under CI (`CI` set to anything but `false`/`0`).
mod support {
    use std::path::{Path, PathBuf};
    use std::process::Command;
    use std::sync::OnceLock;

    use pickcell::perception::onnx::runtime;
    use pickcell_camera::ColorImage;

    /// True under CI.
    pub(crate) fn ci() -> bool {
        std::env::var("CI")
            .map(|v| v != "false" && v != "0")
            .unwrap_or(false)
    }

    /// Skips (returns `None` with a message) or, under CI, fails.
    pub(crate) fn skip<T>(what: &str) -> Option<T> {
        if ci() {
            panic!("{what}; CI must not skip");
        }
        pickcell_camera::shared_data::say_skipped(what);
        None
    }

    /// `Some(())` when libonnxruntime can be found (see `runtime::find_runtime`).
    pub(crate) fn runtime() -> Option<()> {
        match runtime::find_runtime(None) {
            Ok(_) => Some(()),
            Err(e) => skip(&format!("{e}")),
        }
    }

    /// A model file in the shared folder's `models/`.
    pub(crate) fn shared_model(name: &str) -> Option<PathBuf> {
        let path = pickcell_camera::shared_data::shared_path(&format!("models/{name}"))?;
        if path.is_file() {
            Some(path)
        } else {
            skip(&format!("shared model {} is missing", path.display()))
        }
    }

    /// The tabletop scene folders, by name.
    pub(crate) fn tabletop(scene: &str) -> Option<PathBuf> {
        let dir =
            pickcell_camera::shared_data::shared_path(&format!("data/rgbd/tabletop-realsense/{scene}"))?;
        if dir.is_dir() {
            Some(dir)
        } else {
            skip(&format!("scene {} is missing", dir.display()))
        }
    }

    /// The folder the generated test models are in (built once per test binary by
    /// `scripts/make_test_models.py`).
    pub(crate) fn test_models() -> Option<PathBuf> {
        static DIR: OnceLock<Result<PathBuf, String>> = OnceLock::new();
        let dir = DIR.get_or_init(|| {
            let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("onnx-test-models");
            let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/make_test_models.py");
            match Command::new("python3").arg(&script).arg(&out).output() {
                Ok(o) if o.status.success() => Ok(out),
                Ok(o) => Err(format!(
                    "{} failed (pip install onnx numpy): {}",
                    script.display(),
                    String::from_utf8_lossy(&o.stderr).trim()
                )),
                Err(e) => Err(format!("cannot run python3: {e}")),
            }
        });
        match dir {
            Ok(d) => Some(d.clone()),
            Err(e) => skip(e),
        }
    }

    /// Whether Python can import onnxruntime and numpy.
    pub(crate) fn python_onnxruntime() -> Option<()> {
        let ok = Command::new("python3")
            .args(["-c", "import onnxruntime, numpy"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false);
        if ok {
            Some(())
        } else {
            skip("Python onnxruntime/numpy not importable (pip install onnxruntime==1.31.1 numpy)")
        }
    }

    /// Decodes an 8-bit RGB or RGBA PNG into an RGB8 image.
    pub(crate) fn load_png(path: &Path) -> ColorImage {
        let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
        decoder.set_transformations(png::Transformations::EXPAND);
        let mut reader = decoder
            .read_info()
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader
            .next_frame(&mut buf)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(info.bit_depth, png::BitDepth::Eight, "{}", path.display());
        let data = match info.color_type {
            png::ColorType::Rgb => buf[..info.buffer_size()].to_vec(),
            png::ColorType::Rgba => buf[..info.buffer_size()]
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect(),
            other => panic!("{}: colour type {other:?}", path.display()),
        };
        ColorImage {
            width: info.width,
            height: info.height,
            data,
        }
    }
}

use std::path::{Path, PathBuf};

use pickcell::perception::onnx::{
    ExecutionProviderConfig, InferenceThread, LabelsConfig, LayoutChoice, OnnxConfig, OnnxDetector,
    YolactPriors,
};
use pickcell::perception::{Detection, Detector, PerceptionError};
use pickcell_camera::{ColorImage, DepthImage, Frame, Intrinsics};

/// A 128x96 image (the synthetic models ignore its content).
fn grey(width: u32, height: u32) -> ColorImage {
    ColorImage {
        width,
        height,
        data: vec![90; width as usize * height as usize * 3],
    }
}

fn frame_of(color: ColorImage, seq: u64) -> Frame {
    let (w, h) = (color.width, color.height);
    Frame {
        seq,
        device_time: std::time::Duration::from_millis(seq),
        depth: DepthImage {
            width: w,
            height: h,
            data: vec![0; (w * h) as usize],
            scale_m: 0.001,
        },
        intrinsics: Intrinsics {
            width: w,
            height: h,
            fx: 600.0,
            fy: 600.0,
            cx: w as f64 / 2.0,
            cy: h as f64 / 2.0,
        },
        color,
        source: None,
    }
}

fn summary(d: &[Detection]) -> Vec<(u32, f32, [f32; 4], usize)> {
    d.iter()
        .map(|d| (d.class_id, d.score, d.bbox, d.mask.count()))
        .collect()
}

fn synthetic(name: &str) -> Option<PathBuf> {
    support::runtime()?;
    Some(support::test_models()?.join(name))
}

fn startup_error(cfg: &OnnxConfig) -> String {
    match OnnxDetector::new(cfg) {
        Ok(d) => panic!("expected a start-up error, got {d:?}"),
        Err(e) => e.to_string(),
    }
}

// ---- Generated models: decoding through the runtime, checked exactly ----

/// Letterbox 128x96 into 64x64: scale 0.5, 8 rows of padding on top. Anchor 0 (input box
/// [24, 28, 40, 36]) maps to frame [48, 40, 80, 56]; anchor 2 ([8, 18, 12, 22]) to
/// [16, 20, 24, 28]; anchor 1 is suppressed by anchor 0, anchor 3 is below the threshold.
#[test]
fn yolo_detection_only_decodes_exact_boxes_and_box_masks() {
    let Some(model) = synthetic("yolo_det.onnx") else {
        return;
    };
    let mut cfg = OnnxConfig::new(model);
    cfg.labels = Some(LabelsConfig::List {
        names: vec!["can".into(), "bottle".into(), "cup".into()],
    });
    let mut det = OnnxDetector::new(&cfg).expect("loads");
    assert_eq!(det.layout().kind(), "yolo_det");
    assert_eq!(det.input_size(), (64, 64));
    let d = det.detect(&frame_of(grey(128, 96), 7)).expect("decodes");
    assert_eq!(
        summary(&d),
        [
            (1, 0.9, [48.0, 40.0, 80.0, 56.0], 32 * 16),
            (0, 0.6, [16.0, 20.0, 24.0, 28.0], 8 * 8)
        ]
    );
    assert_eq!(d[0].class_name, "bottle");
    assert_eq!(d[0].mask.roi.x, 48);
    assert_eq!(d[0].mask.roi.y, 40);
    // A raised threshold keeps only the best.
    cfg.confidence_threshold = 0.7;
    let mut det = OnnxDetector::new(&cfg).expect("loads");
    assert_eq!(det.detect(&frame_of(grey(128, 96), 8)).expect("decodes").len(), 1);
}

/// The seg model takes names, input size and stride from its ultralytics metadata (its input
/// is dynamic). Anchor 0's coefficients select prototype channel 0, which is positive on
/// prototype columns 0..8: the edge is at input x 32, frame x 64, so the mask is the box's
/// columns 48..64, all 16 rows. Anchor 2 selects the constant channel: its whole box.
#[test]
fn yolo_seg_decodes_masks_exactly_with_names_from_metadata() {
    let Some(model) = synthetic("yolo_seg.onnx") else {
        return;
    };
    let mut det = OnnxDetector::new(&OnnxConfig::new(&model)).expect("loads");
    assert_eq!(det.layout().kind(), "yolo_seg");
    assert_eq!(det.labels(), ["can", "bottle", "it's"]);
    assert_eq!(det.metadata().imgsz, Some([64, 64]));
    assert_eq!(det.metadata().stride, Some(32));
    assert_eq!(det.metadata().task.as_deref(), Some("segment"));
    let d = det.detect(&frame_of(grey(128, 96), 1)).expect("decodes");
    assert_eq!(
        summary(&d),
        [
            (1, 0.9, [48.0, 40.0, 80.0, 56.0], 16 * 16),
            (0, 0.6, [16.0, 20.0, 24.0, 28.0], 8 * 8)
        ]
    );
    for y in 0..96 {
        for x in 0..128 {
            let expected = (48..64).contains(&x) && (40..56).contains(&y);
            assert_eq!(d[0].mask.contains(x, y), expected, "pixel ({x}, {y})");
        }
    }
    // The dynamic input takes a configured size when it fits the stride (32), not otherwise.
    let mut cfg = OnnxConfig::new(&model);
    cfg.input_size_px = Some([96, 64]);
    assert_eq!(
        OnnxDetector::new(&cfg).expect("fits the stride").input_size(),
        (96, 64)
    );
    cfg.input_size_px = Some([100, 64]);
    assert!(startup_error(&cfg).contains("stride 32"));
    // Stage times are recorded.
    let times = det.last_times();
    assert!(times.inference > std::time::Duration::ZERO);
}

/// YOLACT: stretch 128x96 into 64x64 (x scale 0.5, y scale 2/3). Prior 0 decodes to relative
/// [0.375, 0.4375, 0.625, 0.5625], input [24, 28, 40, 36], frame [48, 42, 80, 54]; prior 1
/// (nudged) is removed by Fast NMS; prior 2 is class 0 at 0.7, frame [16, 27, 24, 33]; prior 3
/// is background. Masks: prior 0 gets columns 48..64 of its 12 rows, prior 2 its whole box.
#[test]
fn yolact_decodes_priors_fast_nms_and_hwc_prototypes_exactly() {
    let Some(model) = synthetic("yolact.onnx") else {
        return;
    };
    let mut cfg = OnnxConfig::new(model);
    cfg.labels = Some(LabelsConfig::List {
        names: vec!["paper".into(), "can".into()],
    });
    cfg.confidence_threshold = 0.3;
    cfg.iou_threshold = 0.5;
    let mut det = OnnxDetector::new(&cfg).expect("loads");
    assert_eq!(det.layout().kind(), "yolact");
    let d = det.detect(&frame_of(grey(128, 96), 1)).expect("decodes");
    let s = summary(&d);
    assert_eq!(s.len(), 2, "{s:?}");
    assert_eq!((s[0].0, s[0].1, s[0].3), (1, 0.9, 16 * 12));
    assert_eq!((s[1].0, s[1].1, s[1].3), (0, 0.7, 8 * 6));
    for (got, want) in [
        (s[0].2, [48.0, 42.0, 80.0, 54.0]),
        (s[1].2, [16.0, 27.0, 24.0, 33.0]),
    ] {
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-4, "{got:?} vs {want:?}");
        }
    }
    assert_eq!(d[0].class_name, "can");
}

/// A YOLACT export without priors: refused without `yolact_priors` (the error says what is
/// missing), decoded with them. Prior 0 (centre 0.25, 0.25, size 0.5) is class 1 at 0.9:
/// relative [0, 0, 0.5, 0.5], input [0, 0, 32, 32], frame [0, 0, 64, 48], its mask the
/// prototype block left of input x 32 = the whole box. Prior 3 is class 0 at 0.6, frame
/// [64, 48, 128, 96], constant prototype: the whole box.
#[test]
fn yolact_without_priors_uses_generated_priors() {
    let Some(model) = synthetic("yolact_nopriors.onnx") else {
        return;
    };
    let mut cfg = OnnxConfig::new(model);
    cfg.labels = Some(LabelsConfig::List {
        names: vec!["paper".into(), "can".into()],
    });
    let text = startup_error(&cfg);
    assert!(text.contains("neither priors nor decoded boxes"), "{text}");
    cfg.yolact_priors = Some(YolactPriors {
        max_size_px: 64.0,
        feature_sizes: vec![[2, 2]],
        scales_px: vec![32.0],
        aspect_ratios: vec![1.0],
        square_anchors: true,
    });
    let mut det = OnnxDetector::new(&cfg).expect("loads");
    let d = det.detect(&frame_of(grey(128, 96), 1)).expect("decodes");
    assert_eq!(
        summary(&d),
        [
            (1, 0.9, [0.0, 0.0, 64.0, 48.0], 64 * 48),
            (0, 0.6, [64.0, 48.0, 128.0, 96.0], 64 * 48)
        ]
    );
    // A prior layout of the wrong count is refused.
    cfg.yolact_priors = Some(YolactPriors::default());
    let text = startup_error(&cfg);
    assert!(text.contains("priors (generated from yolact_priors)"), "{text}");
}

#[test]
fn a_model_with_an_unknown_layout_is_refused_listing_its_outputs() {
    let Some(model) = synthetic("unknown.onnx") else {
        return;
    };
    let text = startup_error(&OnnxConfig::new(&model));
    assert!(
        text.contains("logits [1, 1000]") && text.contains("feat [1, 3]"),
        "{text}"
    );
    assert!(text.contains("unknown.onnx"), "{text}");
    let Some(model) = synthetic("two_inputs.onnx") else {
        return;
    };
    let text = startup_error(&OnnxConfig::new(&model));
    assert!(text.contains("2 inputs"), "{text}");
}

#[test]
fn a_forced_layout_that_does_not_fit_is_refused() {
    let Some(model) = synthetic("yolo_det.onnx") else {
        return;
    };
    let mut cfg = OnnxConfig::new(model);
    cfg.layout = LayoutChoice::YoloSeg;
    cfg.labels = Some(LabelsConfig::Coco80);
    let text = startup_error(&cfg);
    assert!(text.contains("output0 [1, 7, 4]"), "{text}");
}

#[test]
fn wrong_class_counts_are_refused_naming_the_source() {
    let Some(model) = synthetic("yolo_det.onnx") else {
        return;
    };
    // No labels configured and no metadata: the default TACO-28 list (28 != 3).
    if let Some(tsv) = pickcell_camera::shared_data::shared_path("data/taco/categories.tsv") {
        let mut cfg = OnnxConfig::new(&model);
        cfg.labels = Some(LabelsConfig::TacoTsv {
            path: tsv,
            level: Default::default(),
        });
        let text = startup_error(&cfg);
        assert!(
            text.contains("28 class names") && text.contains("3 classes"),
            "{text}"
        );
    }
    let mut cfg = OnnxConfig::new(&model);
    cfg.labels = Some(LabelsConfig::Coco80);
    let text = startup_error(&cfg);
    assert!(
        text.contains("80 class names") && text.contains("3 classes"),
        "{text}"
    );
    // A label file that is not there is named.
    cfg.labels = Some(LabelsConfig::File {
        path: "/nonexistent/names.txt".into(),
    });
    assert!(startup_error(&cfg).contains("/nonexistent/names.txt"));
}

#[test]
fn images_of_the_wrong_size_are_bad_frames_not_panics() {
    let Some(model) = synthetic("yolo_det.onnx") else {
        return;
    };
    let mut cfg = OnnxConfig::new(model);
    cfg.labels = Some(LabelsConfig::List {
        names: vec!["a".into(), "b".into(), "c".into()],
    });
    let mut det = OnnxDetector::new(&cfg).expect("loads");
    let mut short = grey(128, 96);
    short.data.truncate(128 * 96 * 3 - 1);
    match det.detect_image(&short, 5) {
        Err(PerceptionError::BadFrame { seq: 5, what }) => assert!(what.contains("RGB8"), "{what}"),
        other => panic!("expected BadFrame, got {other:?}"),
    }
    // Four channels' worth of bytes.
    let rgba = ColorImage {
        width: 10,
        height: 10,
        data: vec![0; 400],
    };
    assert!(matches!(
        det.detect_image(&rgba, 6),
        Err(PerceptionError::BadFrame { .. })
    ));
    let empty = ColorImage {
        width: 0,
        height: 0,
        data: Vec::new(),
    };
    assert!(matches!(
        det.detect_image(&empty, 7),
        Err(PerceptionError::BadFrame { .. })
    ));
    // The detector still works afterwards.
    assert_eq!(det.detect_image(&grey(128, 96), 8).expect("decodes").len(), 2);
}

#[test]
fn missing_and_corrupt_models_are_named() {
    if support::runtime().is_none() {
        return;
    }
    let text = startup_error(&OnnxConfig::new("/nonexistent/model.onnx"));
    assert!(text.contains("/nonexistent/model.onnx"), "{text}");
    let corrupt = Path::new(env!("CARGO_TARGET_TMPDIR")).join("corrupt.onnx");
    std::fs::write(&corrupt, b"this is not a protobuf model \x00\x01\x02").expect("temp file");
    let text = startup_error(&OnnxConfig::new(&corrupt));
    assert!(
        text.contains("corrupt.onnx") && text.contains("not a loadable ONNX model"),
        "{text}"
    );
    let mut cfg = OnnxConfig::new(&corrupt);
    cfg.iou_threshold = 2.0;
    assert!(startup_error(&cfg).contains("onnx.iou_threshold"));
}

#[test]
fn gpu_providers_that_the_cpu_runtime_lacks_are_an_error_not_a_fallback() {
    let Some(model) = synthetic("yolo_det.onnx") else {
        return;
    };
    let providers = pickcell::perception::onnx::runtime::available_providers();
    let mut cfg = OnnxConfig::new(model);
    cfg.labels = Some(LabelsConfig::Coco80);
    cfg.execution_provider = ExecutionProviderConfig::Cuda { device_id: 0 };
    let has_cuda = providers
        .as_ref()
        .is_ok_and(|p| p.contains(&"CUDAExecutionProvider"));
    if has_cuda {
        pickcell_camera::shared_data::say_skipped(
            "this runtime has CUDA; the absent-provider error cannot be shown",
        );
        return;
    }
    let text = startup_error(&cfg);
    assert!(
        text.contains("cuda") && text.contains("CUDAExecutionProvider"),
        "{text}"
    );
    cfg.execution_provider = ExecutionProviderConfig::TensorRt {
        device_id: 0,
        engine_cache_dir: Path::new(env!("CARGO_TARGET_TMPDIR")).join("trt-cache"),
        fp16: false,
    };
    assert!(startup_error(&cfg).contains("TensorrtExecutionProvider"));
}

#[test]
fn the_inference_thread_runs_the_real_detector_and_a_failed_start_stops_it() {
    let Some(model) = synthetic("yolo_seg.onnx") else {
        return;
    };
    let err = InferenceThread::spawn(|| OnnxDetector::new(&OnnxConfig::new("/nonexistent/m.onnx")), 2)
        .expect_err("must not start");
    assert!(err.to_string().contains("/nonexistent/m.onnx"));
    let cfg = OnnxConfig::new(model);
    let thread = InferenceThread::spawn(move || OnnxDetector::new(&cfg), 2).expect("starts");
    assert_eq!(thread.detector_name(), "onnx:yolo_seg");
    thread.submit(frame_of(grey(128, 96), 42));
    let r = thread
        .recv_timeout(std::time::Duration::from_secs(20))
        .expect("a result");
    assert_eq!(r.seq, 42);
    assert_eq!(r.device_time, std::time::Duration::from_millis(42));
    assert_eq!(r.detections.expect("decodes").len(), 2);
    thread.shutdown();
}

// ---- The COCO model on real frames ----

fn coco(model: &str) -> Option<OnnxDetector> {
    support::runtime()?;
    let path = support::shared_model(model)?;
    let mut cfg = OnnxConfig::new(path);
    cfg.labels = Some(LabelsConfig::Coco80);
    cfg.confidence_threshold = 0.35;
    Some(OnnxDetector::new(&cfg).expect("COCO model loads"))
}

fn best(d: &[Detection], class: &str) -> Option<Detection> {
    d.iter()
        .filter(|d| d.class_name == class)
        .max_by(|a, b| a.score.total_cmp(&b.score))
        .cloned()
}

/// The mugs give a `cup` above 0.9, the bowls (and the cylinder, the white mug) a `bowl` above
/// 0.85, as the shared models' README reports for Python onnxruntime. Each best detection's
/// mask is inside its box and covers a plausible share of it, and for the mugs and bowls it is
/// the object in the middle of the table. The cylinder's `bowl` is not the cylinder: it is an
/// object on the shelf at the frame's top-left (box about [0, 14, 72, 60], as Python gives too).
#[test]
fn coco_640_finds_cups_and_bowls_on_the_tabletop_frames() {
    let Some(mut det) = coco("yolov5s-seg-coco-640.onnx") else {
        return;
    };
    let cases = [
        ("blue_mug", "cup", 0.9, true),
        ("red_mug", "cup", 0.9, true),
        ("green_bowl", "bowl", 0.85, true),
        ("white_bowl", "bowl", 0.85, true),
        ("cylinder", "bowl", 0.85, false),
        ("white_mug", "bowl", 0.85, true),
    ];
    for (scene, class, min_score, central) in cases {
        let Some(dir) = support::tabletop(scene) else {
            return;
        };
        let image = support::load_png(&dir.join("color.png"));
        let d = det.detect(&frame_of(image, 0)).expect("inference");
        let b = best(&d, class).unwrap_or_else(|| panic!("{scene}: no {class} in {:?}", summary(&d)));
        assert!(b.score > min_score, "{scene}: {class} {} <= {min_score}", b.score);
        let m = &b.mask;
        assert_eq!((m.frame_width, m.frame_height), (640, 480));
        let area = (b.bbox[2] - b.bbox[0]) * (b.bbox[3] - b.bbox[1]);
        let share = m.count() as f32 / area;
        assert!(
            (0.3..=1.0).contains(&share),
            "{scene}: mask covers {share} of its box"
        );
        for (x, y) in m.pixels() {
            assert!(
                x as f32 + 0.5 >= b.bbox[0]
                    && x as f32 + 0.5 < b.bbox[2]
                    && y as f32 + 0.5 >= b.bbox[1]
                    && y as f32 + 0.5 < b.bbox[3]
            );
        }
        let (cx, cy) = ((b.bbox[0] + b.bbox[2]) / 2.0, (b.bbox[1] + b.bbox[3]) / 2.0);
        assert!(
            !central || (200.0..440.0).contains(&cx) && (150.0..400.0).contains(&cy),
            "{scene}: centre {cx}, {cy}"
        );
    }
}

/// Our scores, boxes and mask sizes against Python onnxruntime with the same preprocessing
/// and decoding (`scripts/onnx_reference.py`), on the same model at 640 and 320.
/// Tolerances: score 2e-3 (two builds of one runtime, float summation order), box 0.5 px,
/// mask pixel count 1 % and centroid 0.5 px (pixels on the 0.5 boundary).
#[test]
fn scores_boxes_and_masks_match_python_onnxruntime() {
    for model in ["yolov5s-seg-coco-640.onnx", "yolov5s-seg-coco-320.onnx"] {
        let Some(mut det) = coco(model) else { return };
        if support::python_onnxruntime().is_none() {
            return;
        }
        let scenes = ["blue_mug", "white_bowl"];
        let Some(dirs) = scenes
            .iter()
            .map(|s| support::tabletop(s))
            .collect::<Option<Vec<_>>>()
        else {
            return;
        };
        let pngs: Vec<PathBuf> = dirs.iter().map(|d| d.join("color.png")).collect();
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/onnx_reference.py");
        let out = std::process::Command::new("python3")
            .arg(&script)
            .arg(support::shared_model(model).expect("checked above"))
            .args(&pngs)
            .args(["--conf", "0.35", "--iou", "0.45", "--threads", "2"])
            .output()
            .expect("python3 runs");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON from the reference");
        for (i, png) in pngs.iter().enumerate() {
            let ours = det
                .detect(&frame_of(support::load_png(png), i as u64))
                .expect("inference");
            let theirs = json["results"][i]["detections"]
                .as_array()
                .expect("detections array");
            assert_eq!(
                ours.len(),
                theirs.len(),
                "{model} {}: {:?} vs {theirs:?}",
                png.display(),
                summary(&ours)
            );
            for (o, t) in ours.iter().zip(theirs) {
                let ctx = format!(
                    "{model} {}: {:?} vs {t}",
                    png.display(),
                    (o.class_id, o.score, o.bbox)
                );
                assert_eq!(
                    u64::from(o.class_id),
                    t["class_id"].as_u64().expect("class_id"),
                    "{ctx}"
                );
                assert!(
                    (f64::from(o.score) - t["score"].as_f64().expect("score")).abs() < 2e-3,
                    "{ctx}"
                );
                for (k, v) in o.bbox.iter().enumerate() {
                    assert!(
                        (f64::from(*v) - t["bbox"][k].as_f64().expect("bbox")).abs() < 0.5,
                        "{ctx}"
                    );
                }
                if o.mask.count() > 0 {
                    let n = o.mask.count() as f64;
                    let (sx, sy) = o
                        .mask
                        .pixels()
                        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x as f64, b + y as f64));
                    let (cx, cy) = (sx / n, sy / n);
                    let c = &t["mask_centroid"];
                    let (tx, ty) = (
                        c[0].as_f64().expect("centroid x"),
                        c[1].as_f64().expect("centroid y"),
                    );
                    assert!(
                        (cx - tx).abs() < 0.5 && (cy - ty).abs() < 0.5,
                        "{ctx}: centroid {cx},{cy}"
                    );
                }
                let their_mask = t["mask_pixels"].as_f64().expect("mask_pixels");
                let our_mask = o.mask.count() as f64;
                assert!(
                    (our_mask - their_mask).abs() <= 0.01 * their_mask.max(100.0),
                    "{ctx}: mask {our_mask} vs {their_mask}"
                );
            }
        }
    }
}

/// The genuine ultralytics export: metadata gives 80 names ('0'..'79'), 320x320, stride 32,
/// task segment; untrained weights detect nothing meaningful, but a frame goes through.
#[test]
fn the_ultralytics_export_loads_with_its_metadata() {
    if support::runtime().is_none() {
        return;
    }
    let Some(path) = support::shared_model("yolov8n-seg-untrained-320.onnx") else {
        return;
    };
    let mut det = OnnxDetector::new(&OnnxConfig::new(path)).expect("loads");
    assert_eq!(det.layout().kind(), "yolo_seg");
    assert_eq!(det.labels().len(), 80);
    assert_eq!(det.labels()[41], "41");
    assert_eq!(det.metadata().imgsz, Some([320, 320]));
    assert_eq!(det.metadata().stride, Some(32));
    assert_eq!(det.metadata().task.as_deref(), Some("segment"));
    assert_eq!(det.input_size(), (320, 320));
    let Some(dir) = support::tabletop("blue_mug") else {
        return;
    };
    let d = det
        .detect(&frame_of(support::load_png(&dir.join("color.png")), 0))
        .expect("inference");
    assert!(d.len() <= 100);
}

/// Decodes a 16-bit grey depth PNG (big-endian, as PNG stores it).
fn load_depth(path: &Path) -> (u32, u32, Vec<u16>) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(
        (info.color_type, info.bit_depth),
        (png::ColorType::Grayscale, png::BitDepth::Sixteen)
    );
    let data = buf[..info.buffer_size()]
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    (info.width, info.height, data)
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// The mask selects the object's depth pixels: deprojected with the scene's intrinsics, the
/// middle 90 % of the cup's and bowl's points span an object-sized width (5-25 cm) and depth
/// range (under 20 cm), where the whole box (table and wall behind included) spans more depth.
#[test]
fn masks_select_object_sized_point_sets_in_depth() {
    let Some(mut det) = coco("yolov5s-seg-coco-640.onnx") else {
        return;
    };
    for (scene, class) in [("blue_mug", "cup"), ("red_mug", "cup"), ("white_bowl", "bowl")] {
        let Some(dir) = support::tabletop(scene) else {
            return;
        };
        let cam: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("camera.json")).expect("camera.json"))
                .expect("camera JSON");
        let f = |k: &str| cam[k].as_f64().unwrap_or_else(|| panic!("camera.json: {k}"));
        let (fx, cx, scale) = (f("fx"), f("cx"), f("depth_scale_m"));
        let (w, _, depth) = load_depth(&dir.join("depth.png"));
        let image = support::load_png(&dir.join("color.png"));
        let d = det.detect(&frame_of(image, 0)).expect("inference");
        let b = best(&d, class).unwrap_or_else(|| panic!("{scene}: no {class}"));
        let points = |pixels: &mut dyn Iterator<Item = (u32, u32)>| -> (Vec<f64>, Vec<f64>) {
            let (mut xs, mut zs) = (Vec::new(), Vec::new());
            for (u, v) in pixels {
                let raw = depth[(v * w + u) as usize];
                if raw > 0 {
                    let z = raw as f64 * scale;
                    xs.push((u as f64 + 0.5 - cx) * z / fx);
                    zs.push(z);
                }
            }
            (xs, zs)
        };
        let (mut xs, mut zs) = points(&mut b.mask.pixels());
        assert!(xs.len() > 1000, "{scene}: {} mask pixels with depth", xs.len());
        let width = percentile(&mut xs, 0.95) - percentile(&mut xs, 0.05);
        let depth_range = percentile(&mut zs, 0.95) - percentile(&mut zs, 0.05);
        eprintln!("{scene}: {class} mask width {width:.3} m, depth range {depth_range:.3} m");
        assert!((0.05..0.25).contains(&width), "{scene}: width {width} m");
        assert!(depth_range < 0.2, "{scene}: depth range {depth_range} m");
        let r = b.mask.roi;
        let mut whole_box = (r.y..r.y + r.h).flat_map(|y| (r.x..r.x + r.w).map(move |x| (x, y)));
        let (_, mut box_zs) = points(&mut whole_box);
        let box_range = percentile(&mut box_zs, 0.95) - percentile(&mut box_zs, 0.05);
        assert!(
            box_range > depth_range,
            "{scene}: box {box_range} m vs mask {depth_range} m"
        );
    }
}

/// The default label set: TACO-28 from the shared `categories.tsv` (60 categories).
#[test]
fn the_shared_taco_list_gives_28_supercategories_and_60_categories() {
    let Some(path) = pickcell_camera::shared_data::shared_path("data/taco/categories.tsv") else {
        return;
    };
    let load = |level| {
        pickcell::perception::onnx::labels::load_labels(&LabelsConfig::TacoTsv {
            path: path.clone(),
            level,
        })
        .expect("the shared TSV parses")
    };
    let sup = load(pickcell::perception::onnx::TacoLevel::Supercategory);
    assert_eq!(sup.len(), 28);
    assert_eq!(
        (sup[0].as_str(), sup[27].as_str()),
        ("Aluminium foil", "Cigarette")
    );
    assert!(sup.iter().any(|s| s == "Bottle") && sup.iter().any(|s| s == "Can"));
    let cat = load(pickcell::perception::onnx::TacoLevel::Category);
    assert_eq!(cat.len(), 60);
    assert_eq!(cat[12], "Drink can");
}
