//! Scene folders played as a camera: one folder (`color.png`, `depth.png`, `camera.json`,
//! optional `instance_label.png`) is one frame.
//!
//! `depth.png` is normally registered to `color.png` (`depth_aligned_to_color: true`). A scene
//! whose depth is not may give `depth_intrinsics` and `color_from_depth` ([`TransformJson`])
//! in `camera.json`, and its depth is aligned like a RealSense bag's; without them it is refused.
//!
//! The configured path is one scene folder (it holds `camera.json`) or a folder of scene
//! folders, searched a few levels deep; scenes play in sorted path order. Every scene is
//! checked when the camera is opened (camera.json, PNG headers and sizes); the pixels are
//! decoded when the frame is captured, and a frame whose pixels cannot be used (an unreadable
//! PNG body, depth all zero) is skipped as [`CameraError::BadFrame`] and counted.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use super::align::align_depth_to_color;
use super::pace::{Clock, Pace, Pacer, SystemClock};
use super::png_io::{png_header, read_color_png, read_depth_png};
use super::{depth_is_empty, format_error, io_error};
use crate::{Camera, CameraError, CameraStats, Frame, Intrinsics};

/// How deep below the configured folder scene folders are searched for.
const MAX_SEARCH_DEPTH: usize = 4;

/// Configuration of a [`ScenesCamera`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenesConfig {
    /// One scene folder, or a folder whose sub-folders (at any depth up to 4) are scenes.
    pub path: PathBuf,
    /// Frames per second; `None` plays as fast as frames are asked for.
    #[serde(default)]
    pub fps: Option<f64>,
    /// Start again after the last scene instead of ending with [`CameraError::EndOfStream`].
    #[serde(default)]
    pub looping: bool,
}

/// The `camera.json` of a scene folder. Keys other than these are metadata (sensor, source,
/// license, instance_masks, ...) and are kept in `metadata`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneCameraJson {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Metres per unit of `depth.png`.
    pub depth_scale_m: f64,
    /// Whether `depth.png` is registered to `color.png`. When false, `depth_intrinsics` and
    /// `color_from_depth` must be given and the depth is aligned when the frame is read.
    pub depth_aligned_to_color: bool,
    /// Intrinsics of the depth camera, for a depth image not aligned to colour.
    #[serde(default)]
    pub depth_intrinsics: Option<Intrinsics>,
    /// Extrinsics from the depth to the colour camera, for a depth image not aligned to colour.
    #[serde(default)]
    pub color_from_depth: Option<TransformJson>,
    /// All other keys.
    #[serde(flatten)]
    pub metadata: serde_json::Map<String, serde_json::Value>,
}

/// A rigid transform in JSON: translation in metres and unit quaternion `[x, y, z, w]` (the
/// order of ROS and of `bag_info.json`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransformJson {
    /// Translation, metres.
    pub t: [f64; 3],
    /// Rotation quaternion `[x, y, z, w]`.
    pub q: [f64; 4],
}

impl TransformJson {
    /// The transform as an isometry; fails on non-finite numbers or a quaternion whose length
    /// is not 1 (within 1e-3).
    pub fn isometry(&self) -> Result<Isometry3<f64>, String> {
        let (t, q) = (self.t, self.q);
        if t.iter().chain(q.iter()).any(|v| !v.is_finite()) {
            return Err(format!("transform t={t:?} q={q:?} is not finite"));
        }
        let quat = Quaternion::new(q[3], q[0], q[1], q[2]);
        let norm = quat.norm();
        if (norm - 1.0).abs() > 1e-3 {
            return Err(format!("rotation quaternion {q:?} has length {norm}, expected 1"));
        }
        Ok(Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_quaternion(quat),
        ))
    }
}

impl SceneCameraJson {
    /// The intrinsics of the colour image (and the registered depth).
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        }
    }
}

/// One checked scene folder.
#[derive(Debug, Clone)]
struct Scene {
    dir: PathBuf,
    intrinsics: Intrinsics,
    depth_scale_m: f32,
    /// Depth intrinsics and `color_from_depth` when the depth must be aligned first.
    unaligned: Option<(Intrinsics, Isometry3<f64>)>,
}

impl Scene {
    /// Reads and checks `camera.json` and the PNG headers of one scene folder.
    fn open(dir: &Path) -> Result<Self, CameraError> {
        let json_path = dir.join("camera.json");
        let text = std::fs::read_to_string(&json_path).map_err(|e| io_error(&json_path, e))?;
        let cam: SceneCameraJson =
            serde_json::from_str(&text).map_err(|e| format_error(&json_path, e.to_string()))?;
        let intrinsics = cam.intrinsics();
        intrinsics.validate().map_err(|e| format_error(&json_path, e))?;
        let scale = cam.depth_scale_m as f32;
        if !(cam.depth_scale_m.is_finite() && scale.is_finite() && scale > 0.0) {
            return Err(format_error(
                &json_path,
                format!(
                    "depth_scale_m = {} is not a finite positive scale",
                    cam.depth_scale_m
                ),
            ));
        }
        let unaligned = if cam.depth_aligned_to_color {
            None
        } else {
            let (Some(depth_intr), Some(tf)) = (cam.depth_intrinsics, cam.color_from_depth) else {
                return Err(format_error(
                    &json_path,
                    "depth_aligned_to_color is false but the keys depth_intrinsics and color_from_depth \
                     (needed to align the depth to colour) are not both given",
                ));
            };
            depth_intr
                .validate()
                .map_err(|e| format_error(&json_path, format!("depth_intrinsics: {e}")))?;
            let color_from_depth = tf
                .isometry()
                .map_err(|e| format_error(&json_path, format!("color_from_depth: {e}")))?;
            Some((depth_intr, color_from_depth))
        };
        let (w, h) = (cam.width, cam.height);
        let (depth_w, depth_h) = unaligned.map(|(d, _)| (d.width, d.height)).unwrap_or((w, h));
        let (w, h) = (cam.width, cam.height);
        let color_path = dir.join("color.png");
        let (cw, ch, _, _) = png_header(&color_path)?;
        if (cw, ch) != (w, h) {
            return Err(format_error(
                &color_path,
                format!("image is {cw}x{ch} but camera.json says {w}x{h}"),
            ));
        }
        let depth_path = dir.join("depth.png");
        let (dw, dh, dtype, dbits) = png_header(&depth_path)?;
        if (dw, dh) != (depth_w, depth_h) {
            return Err(format_error(
                &depth_path,
                format!("image is {dw}x{dh} but camera.json says {depth_w}x{depth_h}"),
            ));
        }
        if dtype != png::ColorType::Grayscale || dbits != png::BitDepth::Sixteen {
            return Err(format_error(
                &depth_path,
                format!("depth PNG is {dtype:?} with {dbits:?} bits, expected 16-bit grayscale"),
            ));
        }
        let label_path = dir.join("instance_label.png");
        if label_path.exists() {
            let (lw, lh, _, _) = png_header(&label_path)?;
            if (lw, lh) != (w, h) {
                return Err(format_error(
                    &label_path,
                    format!("image is {lw}x{lh} but camera.json says {w}x{h}"),
                ));
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            intrinsics,
            depth_scale_m: scale,
            unaligned,
        })
    }

    /// Decodes the scene's pixels into a frame.
    fn load(&self, seq: u64, device_time: Duration) -> Result<Frame, String> {
        let color = read_color_png(&self.dir.join("color.png")).map_err(|e| e.to_string())?;
        let depth_path = self.dir.join("depth.png");
        let mut depth = read_depth_png(&depth_path, self.depth_scale_m).map_err(|e| e.to_string())?;
        if let Some((depth_intr, color_from_depth)) = &self.unaligned {
            if depth_is_empty(&depth.data) {
                return Err(format!("{}: depth is zero everywhere", depth_path.display()));
            }
            depth = align_depth_to_color(&depth, depth_intr, &self.intrinsics, color_from_depth)
                .map_err(|e| format!("{}: {e}", depth_path.display()))?;
        }
        let frame = Frame {
            seq,
            device_time,
            color,
            depth,
            intrinsics: self.intrinsics,
            source: Some(self.dir.clone()),
        };
        frame
            .validate()
            .map_err(|e| format!("{}: {e}", self.dir.display()))?;
        if depth_is_empty(&frame.depth.data) {
            return Err(format!(
                "{}: depth is zero everywhere",
                self.dir.join("depth.png").display()
            ));
        }
        Ok(frame)
    }
}

/// Finds the scene folders at or below `root`, in sorted order.
fn find_scenes(root: &Path) -> Result<Vec<PathBuf>, CameraError> {
    fn walk(dir: &Path, depth: usize, out: &mut Vec<PathBuf>) -> Result<(), CameraError> {
        if dir.join("camera.json").is_file() {
            out.push(dir.to_path_buf());
            return Ok(());
        }
        if depth == MAX_SEARCH_DEPTH {
            return Ok(());
        }
        let mut subdirs = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(|e| io_error(dir, e))? {
            let entry = entry.map_err(|e| io_error(dir, e))?;
            let path = entry.path();
            if path.is_dir() {
                subdirs.push(path);
            }
        }
        subdirs.sort();
        for sub in subdirs {
            walk(&sub, depth + 1, out)?;
        }
        Ok(())
    }
    if !root.is_dir() {
        return Err(io_error(
            root,
            std::io::Error::new(std::io::ErrorKind::NotFound, "scene folder not found"),
        ));
    }
    let mut out = Vec::new();
    walk(root, 0, &mut out)?;
    if out.is_empty() {
        return Err(format_error(
            root,
            format!(
                "no scene folder (one holding camera.json) at or below it, {MAX_SEARCH_DEPTH} levels deep"
            ),
        ));
    }
    Ok(out)
}

/// Where playback stands.
#[derive(Debug)]
struct Cursor {
    next: usize,
    seq: u64,
    ended: bool,
    pacer: Pacer,
}

/// Scene folders played as an RGB-D camera (see the module docs).
#[derive(Debug)]
pub struct ScenesCamera {
    scenes: Vec<Scene>,
    looping: bool,
    clock: Arc<dyn Clock>,
    // Held only to pick the next scene and its due time, never while sleeping or decoding.
    cursor: Mutex<Cursor>,
    // Decoded frames kept for looping streams (a scene is decoded once); held while one
    // entry is read or written.
    cache: Mutex<Vec<Option<Frame>>>,
    delivered: AtomicU64,
    skipped: AtomicU64,
    last_index: AtomicUsize,
}

impl ScenesCamera {
    /// Opens the scenes of `config` on the system clock. Fails on the first unusable file.
    pub fn open(config: &ScenesConfig) -> Result<Self, CameraError> {
        Self::open_with_clock(config, Arc::new(SystemClock::new()))
    }

    /// Opens the scenes of `config`, pacing on `clock`.
    pub fn open_with_clock(config: &ScenesConfig, clock: Arc<dyn Clock>) -> Result<Self, CameraError> {
        let pace = match config.fps {
            Some(fps) => Pace::Fps(fps),
            None => Pace::Max,
        };
        pace.validate().map_err(CameraError::Config)?;
        let scenes = find_scenes(&config.path)?
            .iter()
            .map(|dir| Scene::open(dir))
            .collect::<Result<Vec<_>, _>>()?;
        let wrap_gap = match pace {
            Pace::Fps(fps) => Duration::try_from_secs_f64(1.0 / fps).unwrap_or(Duration::ZERO),
            _ => Duration::ZERO,
        };
        tracing::info!(path = %config.path.display(), scenes = scenes.len(), "scene folders opened");
        let n = scenes.len();
        Ok(Self {
            scenes,
            looping: config.looping,
            clock,
            cursor: Mutex::new(Cursor {
                next: 0,
                seq: 0,
                ended: false,
                pacer: Pacer::new(pace, wrap_gap),
            }),
            cache: Mutex::new(vec![None; if config.looping { n } else { 0 }]),
            delivered: AtomicU64::new(0),
            skipped: AtomicU64::new(0),
            last_index: AtomicUsize::new(0),
        })
    }

    /// The scene folders, in playing order.
    pub fn scene_dirs(&self) -> Vec<PathBuf> {
        self.scenes.iter().map(|s| s.dir.clone()).collect()
    }

    fn cursor(&self) -> MutexGuard<'_, Cursor> {
        // The cursor is plain data, consistent after every statement: a poisoned lock is usable.
        self.cursor.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn cached(&self, index: usize) -> Option<Frame> {
        let cache = self.cache.lock().unwrap_or_else(|p| p.into_inner());
        cache.get(index).and_then(|f| f.clone())
    }

    fn store(&self, index: usize, frame: &Frame) {
        let mut cache = self.cache.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(slot) = cache.get_mut(index) {
            *slot = Some(frame.clone());
        }
    }
}

impl Camera for ScenesCamera {
    fn capture(&self) -> Result<Frame, CameraError> {
        let (index, seq, due) = {
            let mut c = self.cursor();
            if c.ended {
                return Err(CameraError::EndOfStream);
            }
            if c.next >= self.scenes.len() {
                if !self.looping {
                    c.ended = true;
                    return Err(CameraError::EndOfStream);
                }
                c.next = 0;
            }
            let index = c.next;
            let seq = c.seq;
            c.next += 1;
            c.seq += 1;
            let due = c.pacer.next_due(self.clock.now(), Duration::ZERO);
            (index, seq, due)
        };
        self.clock.sleep_until(due);
        let scene = &self.scenes[index];
        let loaded = match self.cached(index) {
            Some(frame) => Ok(frame),
            None => scene.load(seq, due),
        };
        match loaded {
            Ok(mut frame) => {
                self.store(index, &frame);
                frame.seq = seq;
                frame.device_time = due;
                self.last_index.store(index, Ordering::Relaxed);
                self.delivered.fetch_add(1, Ordering::Relaxed);
                Ok(frame)
            }
            Err(what) => {
                self.skipped.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(seq, %what, "scene frame skipped");
                Err(CameraError::BadFrame { seq, what })
            }
        }
    }

    /// The intrinsics of the scene delivered last (of the first scene before any): scenes may
    /// differ, and every frame carries its own.
    fn intrinsics(&self) -> Intrinsics {
        let index = self.last_index.load(Ordering::Relaxed);
        // open() guarantees at least one scene, and indexes stored are in range.
        self.scenes.get(index).unwrap_or(&self.scenes[0]).intrinsics
    }

    fn stats(&self) -> CameraStats {
        CameraStats {
            delivered: self.delivered.load(Ordering::Relaxed),
            skipped: self.skipped.load(Ordering::Relaxed),
        }
    }
}
