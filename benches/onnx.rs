//! ONNX detector benchmarks: preprocessing, inference and post-processing per frame at 320 and
//! 640 on 2 intra-op threads, and end-to-end next to Python onnxruntime on the same model and
//! image in the same run (`scripts/bench_onnx_python.py`, run back to back with ours).
//!
//! Post-processing is timed on the real frame's outputs and on a made-up 640 output with
//! exactly 100 candidates above the threshold (target: pre + post under 2 ms at 640).
//!
//! `cargo bench --bench onnx`; `PICKCELL_BENCH_QUICK=1` for a short run (CI). Needs
//! libonnxruntime (`scripts/install_onnxruntime.sh`) and the shared models
//! (`PICKCELL_SHARED`); Python onnxruntime for the comparison column.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use std::hint::black_box;

use criterion::Criterion;
use pickcell::perception::onnx::{LabelsConfig, OnnxConfig, OnnxDetector, RawTensor};
use pickcell_camera::ColorImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn quick() -> bool {
    std::env::var("PICKCELL_BENCH_QUICK").is_ok_and(|v| v != "0" && !v.is_empty())
}

fn load_png(path: &Path) -> Option<ColorImage> {
    let file = std::fs::File::open(path).ok()?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().ok()?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).ok()?;
    let data = match info.color_type {
        png::ColorType::Rgb => buf[..info.buffer_size()].to_vec(),
        png::ColorType::Rgba => buf[..info.buffer_size()]
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        _ => return None,
    };
    Some(ColorImage {
        width: info.width,
        height: info.height,
        data,
    })
}

fn detector(model: &Path, conf: f32) -> Option<OnnxDetector> {
    let mut cfg = OnnxConfig::new(model);
    cfg.labels = Some(LabelsConfig::Coco80);
    cfg.intra_threads = 2;
    cfg.confidence_threshold = conf;
    match OnnxDetector::new(&cfg) {
        Ok(d) => Some(d),
        Err(e) => {
            let ci = std::env::var("CI").is_ok_and(|v| v != "false" && v != "0");
            assert!(!ci, "{}: {e}; CI must not skip the benchmark", model.display());
            eprintln!("SKIPPED {}: {e}", model.display());
            None
        }
    }
}

/// A 640 output (`[1, 116, 25200]`, `[1, 32, 160, 160]`) with exactly 100 anchors above the
/// threshold: boxes on a 10 x 10 grid over the letterboxed frame (so NMS keeps them all),
/// random classes, scores in 0.5..1, coefficients and prototypes random.
fn hundred_candidates() -> Vec<RawTensor> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (rows, n) = (116usize, 25200usize);
    let mut out0 = vec![0f32; rows * n];
    for r in 4..84 {
        for a in 0..n {
            out0[r * n + a] = rng.random_range(0.0..0.2);
        }
    }
    for k in 0..100 {
        let a = k * 251;
        let (gx, gy) = ((k % 10) as f32, (k / 10) as f32);
        out0[a] = 32.0 + gx * 64.0;
        out0[n + a] = 80.0 + 24.0 + gy * 48.0;
        out0[2 * n + a] = 56.0;
        out0[3 * n + a] = 40.0;
        out0[(4 + rng.random_range(0..80)) * n + a] = rng.random_range(0.5..1.0);
        for c in 84..116 {
            out0[c * n + a] = rng.random_range(-1.0..1.0);
        }
    }
    let protos: Vec<f32> = (0..32 * 160 * 160).map(|_| rng.random_range(-1.0..1.0)).collect();
    vec![
        RawTensor {
            name: "output0".into(),
            shape: vec![1, rows, n],
            data: out0,
        },
        RawTensor {
            name: "output1".into(),
            shape: vec![1, 32, 160, 160],
            data: protos,
        },
    ]
}

#[derive(Debug, Default, Clone, Copy)]
struct Stages {
    pre_ms: f64,
    infer_ms: f64,
    post_ms: f64,
    /// Process CPU time per frame, all threads.
    cpu_ms: f64,
}

impl Stages {
    fn total(&self) -> f64 {
        self.pre_ms + self.infer_ms + self.post_ms
    }
}

/// Per-stage medians over rounds.
fn combine(rounds: &[Stages]) -> Stages {
    let m = |f: fn(&Stages) -> f64| median(rounds.iter().map(f).collect());
    Stages {
        pre_ms: m(|s| s.pre_ms),
        infer_ms: m(|s| s.infer_ms),
        post_ms: m(|s| s.post_ms),
        cpu_ms: m(|s| s.cpu_ms),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() { f64::NAN } else { v[v.len() / 2] }
}

/// Our stage medians over `iters` frames through `detect_image`.
fn ours(det: &mut OnnxDetector, image: &ColorImage, iters: usize) -> Stages {
    let (mut pre, mut inf, mut post) = (Vec::new(), Vec::new(), Vec::new());
    let cpu0 = process_cpu();
    for i in 0..iters {
        if det.detect_image(image, i as u64).is_err() {
            break;
        }
        let t = det.last_times();
        pre.push(t.preprocess.as_secs_f64() * 1e3);
        inf.push(t.inference.as_secs_f64() * 1e3);
        post.push(t.postprocess.as_secs_f64() * 1e3);
    }
    let cpu_ms = match (cpu0, process_cpu()) {
        (Some(a), Some(b)) if !pre.is_empty() => (b - a).as_secs_f64() * 1e3 / pre.len() as f64,
        _ => f64::NAN,
    };
    Stages {
        pre_ms: median(pre),
        infer_ms: median(inf),
        post_ms: median(post),
        cpu_ms,
    }
}

fn python(model: &Path, image: &Path, iters: usize) -> Option<Stages> {
    // Python's per-frame medians and CPU time come from the script; its warm-up (2 frames)
    // is outside the timed frames, as ours is (the detector warmed up at start).
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/bench_onnx_python.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(model)
        .arg(image)
        .args(["--iters", &iters.to_string(), "--threads", "2", "--conf", "0.25"])
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!(
            "Python column skipped: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
        return None;
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
    Some(Stages {
        pre_ms: v["preprocess_ms"].as_f64()?,
        infer_ms: v["inference_ms"].as_f64()?,
        post_ms: v["postprocess_ms"].as_f64()?,
        cpu_ms: v["cpu_ms"].as_f64()?,
    })
}

/// CPU time this process has used (all threads), from `/proc/self/stat` (clock ticks, 100 Hz);
/// `None` where that file is unavailable.
fn process_cpu() -> Option<Duration> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks: u64 = fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?;
    Some(Duration::from_millis(ticks * 10))
}

/// CPU milliseconds per call of `f`, over enough calls to use about `budget` of CPU (the
/// 10 ms tick makes shorter runs meaningless). On a shared machine this is steadier than wall
/// time, which counts the time other jobs held the core.
fn cpu_ms_per_call(budget: Duration, mut f: impl FnMut()) -> Option<f64> {
    let start = process_cpu()?;
    let wall = std::time::Instant::now();
    let mut calls = 0u64;
    while process_cpu()? - start < budget && wall.elapsed() < budget * 20 {
        for _ in 0..10 {
            f();
        }
        calls += 10;
    }
    Some((process_cpu()? - start).as_secs_f64() * 1e3 / calls as f64)
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

fn main() {
    let Some(shared) = pickcell_camera::shared_data::shared_dir() else {
        return;
    };
    let image_path: PathBuf = shared.join("data/rgbd/tabletop-realsense/blue_mug/color.png");
    let Some(image) = load_png(&image_path) else {
        eprintln!("SKIPPED: cannot read {}", image_path.display());
        return;
    };
    let quick = quick();
    // `PICKCELL_BENCH_STAGES_ONLY=1`: the criterion stages without the end-to-end comparison.
    let stages_only = std::env::var("PICKCELL_BENCH_STAGES_ONLY").is_ok_and(|v| v == "1");
    let mut c = Criterion::default()
        .configure_from_args()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(if quick { 100 } else { 500 }))
        .measurement_time(Duration::from_secs(if quick { 1 } else { 5 }));

    let mut table = Vec::new();
    let mut cpu_rows = Vec::new();
    for size in [320u32, 640] {
        let model = shared.join(format!("models/yolov5s-seg-coco-{size}.onnx"));
        let Some(mut det) = detector(&model, 0.25) else {
            return;
        };
        c.bench_function(&format!("onnx/{size}/preprocess"), |b| {
            b.iter(|| black_box(det.preprocess(black_box(&image)).map(|t| t.pad_top)))
        });
        let t = match det.preprocess(&image) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("SKIPPED: {e}");
                return;
            }
        };
        let raw = match det.infer_raw() {
            Ok(r) => r,
            Err(e) => {
                eprintln!("SKIPPED: {e}");
                return;
            }
        };
        c.bench_function(&format!("onnx/{size}/postprocess_frame"), |b| {
            b.iter(|| black_box(det.postprocess(black_box(&raw), &t).map(|d| d.len())))
        });
        if size == 640 {
            let made_up = hundred_candidates();
            let n = det.postprocess(&made_up, &t).map(|d| d.len()).unwrap_or(0);
            eprintln!("made-up 640 output: {n} detections after NMS (100 candidates)");
            let shape = pickcell::perception::onnx::yolo::YoloShape {
                num_classes: 80,
                num_coeffs: 32,
                num_anchors: 25200,
            };
            c.bench_function("onnx/640/candidate_scan_100", |b| {
                b.iter(|| {
                    black_box(
                        pickcell::perception::onnx::yolo::candidates(
                            black_box(&made_up[0].data),
                            &shape,
                            0.25,
                        )
                        .map(|c| c.len()),
                    )
                })
            });
            c.bench_function("onnx/640/postprocess_100_candidates", |b| {
                b.iter(|| black_box(det.postprocess(black_box(&made_up), &t).map(|d| d.len())))
            });
        }
        c.bench_function(&format!("onnx/{size}/inference"), |b| {
            b.iter(|| black_box(det.infer_raw().map(|r| r.len())))
        });

        let budget = Duration::from_millis(if quick { 300 } else { 2000 });
        let pre_cpu = cpu_ms_per_call(budget, || {
            let _ = black_box(det.preprocess(black_box(&image)));
        });
        let post_cpu = cpu_ms_per_call(budget, || {
            let _ = black_box(det.postprocess(black_box(&raw), &t));
        });
        let post100_cpu = if size == 640 {
            let made_up = hundred_candidates();
            cpu_ms_per_call(budget, || {
                let _ = black_box(det.postprocess(black_box(&made_up), &t));
            })
        } else {
            None
        };
        cpu_rows.push((size, pre_cpu, post_cpu, post100_cpu));
        if stages_only {
            continue;
        }
        // End to end, ours and Python back to back in alternating rounds (ours, Python, ours,
        // Python, ...), each side the median of its round medians, so load changes hit both.
        let (rounds, iters) = if quick { (1, 3) } else { (4, 6) };
        let load_before = load_average();
        let (mut our_rounds, mut py_rounds) = (Vec::new(), Vec::new());
        for _ in 0..rounds {
            our_rounds.push(ours(&mut det, &image, iters));
            if let Some(p) = python(&model, &image_path, iters) {
                py_rounds.push(p);
            }
        }
        let py = (!py_rounds.is_empty()).then(|| combine(&py_rounds));
        table.push((size, combine(&our_rounds), py, load_before, load_average()));
    }

    println!(
        "\nEnd to end, medians per frame (ms), 2 intra-op threads, {}",
        image_path.display()
    );
    println!("| input | stage | pickcell (Rust, ort) | Python onnxruntime | load avg before / after |");
    println!("|---|---|---|---|---|");
    for (size, our, py, before, after) in table {
        let p = py.unwrap_or(Stages {
            pre_ms: f64::NAN,
            infer_ms: f64::NAN,
            post_ms: f64::NAN,
            cpu_ms: f64::NAN,
        });
        for (stage, o, q) in [
            ("preprocess", our.pre_ms, p.pre_ms),
            ("inference", our.infer_ms, p.infer_ms),
            ("postprocess", our.post_ms, p.post_ms),
            ("total", our.total(), p.total()),
            ("CPU per frame", our.cpu_ms, p.cpu_ms),
        ] {
            println!("| {size} | {stage} | {o:.2} | {q:.2} | {before} / {after} |");
        }
        let ratio = our.total() / p.total();
        println!("| {size} | ours / Python, wall | {ratio:.3} | (target <= 1.05) | |");
        let ratio = our.cpu_ms / p.cpu_ms;
        println!("| {size} | ours / Python, CPU | {ratio:.3} | | |");
    }
    println!(
        "\nCPU time per call (ms, process CPU over >= 0.3 s of work), load {}",
        load_average()
    );
    println!(
        "| input | preprocess | postprocess (frame) | postprocess (100 candidates) | pre + post (100) |"
    );
    println!("|---|---|---|---|---|");
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
    for (size, pre, post, post100) in cpu_rows {
        let sum = match (pre, post100) {
            (Some(a), Some(b)) => Some(a + b),
            _ => None,
        };
        println!(
            "| {size} | {} | {} | {} | {} |",
            f(pre),
            f(post),
            f(post100),
            f(sum)
        );
    }
    c.final_summary();
}
