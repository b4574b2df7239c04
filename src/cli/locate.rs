//! `pickcell locate`: frames from the configured camera (or a recording named on the command
//! line) through the detector and localization, printed as a table or JSON, with an overlay
//! picture of the last frame.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use pickcell_camera::CameraError;

use crate::config::{CameraConfig, Config, DetectorConfig};
use crate::localize::{FrameReport, InstanceReport};
use crate::overlay::{GraspMarker, OverlayItem, render_overlay, write_png};
use crate::perception::mask_file::MaskFileConfig;
use crate::pipeline::{Perception, build_camera, build_detector};

/// Arguments of `pickcell locate`.
#[derive(Debug, clap::Args)]
pub struct LocateArgs {
    /// Config file (TOML). Without it the embedded default runs: simulated scene, model-free detector.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Replay scene folders (`color.png`, `depth.png`, `camera.json`) instead of the configured camera.
    #[arg(long, conflicts_with = "bag")]
    pub scene: Option<PathBuf>,
    /// Replay a RealSense `.bag` instead of the configured camera.
    #[arg(long)]
    pub bag: Option<PathBuf>,
    /// Detector instead of the configured one: `model_free`, `mask_file` (instance_label.png
    /// beside each recorded scene) or `onnx` (with `--model`).
    #[arg(long, value_parser = ["model_free", "mask_file", "onnx"])]
    pub detector: Option<String>,
    /// ONNX model for `--detector onnx`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Class names for `--detector onnx` when the model carries none: `coco80`, `taco28`,
    /// `taco60`, a `.tsv` (TACO's categories) or a file with one name a line.
    #[arg(long)]
    pub labels: Option<String>,
    /// Score threshold for `--detector onnx` (0..1).
    #[arg(long)]
    pub confidence: Option<f32>,
    /// Frames to process; default: 1 from a live or simulated camera, every frame of a recording.
    #[arg(long)]
    pub frames: Option<u64>,
    /// Print one JSON object per frame (one line each) instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the overlay picture (masks, boxes, grasp axes, labels) of the last frame here.
    #[arg(long)]
    pub overlay: Option<PathBuf>,
}

/// The config `locate` runs with: the file or the embedded default, with the command line's
/// camera and detector choices applied, validated again after them.
pub fn effective_config(args: &LocateArgs) -> anyhow::Result<Config> {
    let mut config = match &args.config {
        Some(path) => Config::load(path)?,
        None => Config::embedded_default()?,
    };
    if let Some(dir) = &args.scene {
        config.camera = CameraConfig::Scenes(pickcell_camera::recorded::ScenesConfig {
            path: dir.clone(),
            fps: None,
            looping: false,
        });
    }
    if let Some(bag) = &args.bag {
        config.camera = CameraConfig::Bag(pickcell_camera::recorded::BagConfig {
            path: bag.clone(),
            pace: pickcell_camera::recorded::Pace::Max,
            looping: false,
        });
    }
    match (args.detector.as_deref(), &args.model) {
        (Some("onnx"), Some(model)) | (None, Some(model)) => {
            let mut onnx = match &config.detector {
                DetectorConfig::Onnx(existing) => existing.clone(),
                _ => crate::perception::onnx::OnnxConfig::new(model.clone()),
            };
            onnx.model = model.clone();
            config.detector = DetectorConfig::Onnx(onnx);
        }
        (Some("onnx"), None) => {
            if !matches!(config.detector, DetectorConfig::Onnx(_)) {
                anyhow::bail!("--detector onnx needs --model FILE (or a config whose [detector] is onnx)");
            }
        }
        (Some("mask_file"), _) => {
            config.detector = DetectorConfig::MaskFile(MaskFileConfig { label_path: None })
        }
        (Some("model_free"), _) => {
            if !matches!(config.detector, DetectorConfig::ModelFree(_)) {
                config.detector = DetectorConfig::ModelFree(Default::default());
            }
        }
        (Some(other), _) => anyhow::bail!("unknown detector {other}"),
        (None, None) => {}
    }
    if let DetectorConfig::Onnx(onnx) = &mut config.detector {
        if let Some(labels) = &args.labels {
            onnx.labels = Some(crate::perception::onnx::LabelsConfig::from_cli(labels));
        }
        if let Some(c) = args.confidence {
            onnx.confidence_threshold = c;
        }
    } else if args.labels.is_some() || args.confidence.is_some() {
        anyhow::bail!("--labels and --confidence apply to --detector onnx only");
    }
    let problems = config.validate();
    if !problems.is_empty() {
        let file = args
            .config
            .clone()
            .unwrap_or_else(|| PathBuf::from(crate::config::EMBEDDED_NAME));
        return Err(crate::config::ConfigError { file, problems }.into());
    }
    Ok(config)
}

/// Runs `pickcell locate`.
pub fn run(args: &LocateArgs) -> anyhow::Result<()> {
    let config = effective_config(args)?;
    let live = matches!(config.camera, CameraConfig::Sim(_));
    let limit = args.frames.or(if live { Some(1) } else { None });
    let camera = build_camera(&config.camera)?;
    let detector = build_detector(&config.detector)?;
    let mut perception = Perception::new(detector, &config)?;
    let base_from_camera = *perception.localizer().base_from_camera();
    tracing::info!(detector = perception.detector_name(), limit = ?limit, "locate started");

    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut processed = 0u64;
    let mut skipped = 0u64;
    let mut last_overlay: Option<(
        pickcell_camera::Frame,
        FrameReport,
        Vec<crate::perception::Detection>,
    )> = None;
    while limit.is_none_or(|n| processed < n) {
        let frame = match camera.capture() {
            Ok(frame) => frame,
            Err(CameraError::EndOfStream) => break,
            Err(e @ CameraError::BadFrame { .. }) => {
                skipped += 1;
                tracing::warn!(error = %e, "frame skipped");
                continue;
            }
            Err(e) => return Err(e).context("camera"),
        };
        let started = Instant::now();
        let (detections, report) = match perception.process(&frame) {
            Ok(result) => result,
            Err(e) => {
                skipped += 1;
                tracing::warn!(seq = frame.seq, error = %e, "frame skipped");
                continue;
            }
        };
        let elapsed = started.elapsed();
        processed += 1;
        if args.json {
            serde_json::to_writer(&mut out, &report).context("writing JSON")?;
            writeln!(out).context("writing to stdout")?;
        } else {
            print_table(
                &mut out,
                &report,
                perception.detector_name(),
                elapsed.as_secs_f64() * 1e3,
            )
            .context("writing to stdout")?;
        }
        if args.overlay.is_some() {
            last_overlay = Some((frame, report, detections));
        }
    }
    if let (Some(path), Some((frame, report, detections))) = (&args.overlay, &last_overlay) {
        write_overlay(path, &base_from_camera, frame, report, detections)?;
    }
    let stats = camera.stats();
    tracing::info!(processed, skipped, camera_skipped = stats.skipped, "locate done");
    if !args.json {
        writeln!(out, "{processed} frame(s) processed, {skipped} skipped").context("writing to stdout")?;
    }
    if processed == 0 {
        anyhow::bail!("no frame could be processed ({skipped} skipped)");
    }
    Ok(())
}

/// Overlay items for a frame's report: mask, box, grasp and rejection of every instance.
pub fn overlay_items(
    report: &FrameReport,
    detections: &[crate::perception::Detection],
    localizer_base_from_camera: &nalgebra::Isometry3<f64>,
) -> Vec<OverlayItem> {
    let camera_from_base = localizer_base_from_camera.inverse();
    report
        .instances
        .iter()
        .zip(detections)
        .map(|(inst, det)| {
            let mut item = OverlayItem::from_detection(inst.id, det);
            item.rejection = inst.rejection.as_ref().map(|r| r.short());
            item.obb_corners_in_camera = inst.obb_in_camera.as_ref().map(|b| b.corners());
            item.grasp = inst.grasp.as_ref().map(|g| {
                let origin =
                    camera_from_base * nalgebra::Point3::new(g.tcp_pose[0], g.tcp_pose[1], g.tcp_pose[2]);
                GraspMarker {
                    origin_in_camera: origin,
                    approach_in_camera: camera_from_base * nalgebra::Vector3::from(g.approach_in_base),
                    closing_in_camera: camera_from_base * nalgebra::Vector3::from(g.closing_in_base),
                    length_m: 0.05,
                }
            });
            item
        })
        .collect()
}

fn write_overlay(
    path: &Path,
    base_from_camera: &nalgebra::Isometry3<f64>,
    frame: &pickcell_camera::Frame,
    report: &FrameReport,
    detections: &[crate::perception::Detection],
) -> anyhow::Result<()> {
    let items = overlay_items(report, detections, base_from_camera);
    let image = render_overlay(&frame.color, &frame.intrinsics, &items);
    write_png(path, &image).with_context(|| format!("writing overlay {}", path.display()))?;
    Ok(())
}

fn print_table(
    out: &mut impl Write,
    report: &FrameReport,
    detector: &str,
    elapsed_ms: f64,
) -> std::io::Result<()> {
    let source = report.source.as_deref().unwrap_or("-");
    writeln!(
        out,
        "frame {} t={:.3}s source={} detector={} instances={} ({:.1} ms)",
        report.seq,
        report.device_time_s,
        source,
        detector,
        report.instances.len(),
        elapsed_ms
    )?;
    if let Some(p) = &report.support_plane {
        writeln!(
            out,
            "  support plane (camera): n=[{:.3} {:.3} {:.3}] d={:.3} m, {} inliers",
            p.normal[0], p.normal[1], p.normal[2], p.offset_m, p.inliers
        )?;
    }
    writeln!(
        out,
        "  {:>3} {:<22} {:>5} {:>7} {:>7} {:>7} {:>6}  {:<24} {:<20} result",
        "id", "class", "score", "mask_px", "points", "kept", "rm%", "centre base (m)", "extents (mm)"
    )?;
    for inst in &report.instances {
        writeln!(out, "  {}", instance_row(inst))?;
    }
    Ok(())
}

fn instance_row(inst: &InstanceReport) -> String {
    let centre = inst
        .obb_in_base
        .map(|b| {
            format!(
                "{:+.3} {:+.3} {:+.3}",
                b.center_m[0], b.center_m[1], b.center_m[2]
            )
        })
        .unwrap_or_else(|| "-".into());
    let extents = inst
        .obb_in_base
        .map(|b| {
            format!(
                "{:.0}x{:.0}x{:.0}",
                b.extents_m[0] * 1e3,
                b.extents_m[1] * 1e3,
                b.extents_m[2] * 1e3
            )
        })
        .unwrap_or_else(|| "-".into());
    let result = match (&inst.grasp, &inst.rejection) {
        (Some(g), _) => format!(
            "grasp [{:.3} {:.3} {:.3} {:.3} {:.3} {:.3}] open {:.0} mm",
            g.tcp_pose[0],
            g.tcp_pose[1],
            g.tcp_pose[2],
            g.tcp_pose[3],
            g.tcp_pose[4],
            g.tcp_pose[5],
            g.opening_m * 1e3
        ),
        (None, Some(r)) => format!("rejected: {r}"),
        (None, None) => "-".into(),
    };
    let class: String = inst.class_name.chars().take(22).collect();
    format!(
        "{:>3} {:<22} {:>5.2} {:>7} {:>7} {:>7} {:>6.1}  {:<24} {:<20} {}",
        inst.id,
        class,
        inst.score,
        inst.mask_pixels,
        inst.points_in_mask,
        inst.kept,
        inst.removal_rate * 100.0,
        centre,
        extents,
        result
    )
}
