//! Perception: the [`Detector`] trait and the [`Detection`] every detector returns.
//!
//! A detector takes an RGB-D [`Frame`] and returns instances, each with a class, a score, a
//! box and a [`Mask`] in the frame's pixels, so that the mask selects depth pixels exactly
//! (seed 1, formula 2). Localization does not care which detector ran.

use pickcell_camera::Frame;

pub mod mask_file;
pub mod model_free;
pub mod onnx;

/// A rectangle of pixels: columns `x..x + w`, rows `y..y + h`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PixelRect {
    /// First column.
    pub x: u32,
    /// First row.
    pub y: u32,
    /// Width in pixels.
    pub w: u32,
    /// Height in pixels.
    pub h: u32,
}

/// An instance mask over a frame, stored densely inside its bounding rectangle `roi`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    /// Width of the frame the mask belongs to.
    pub frame_width: u32,
    /// Height of the frame the mask belongs to.
    pub frame_height: u32,
    /// The rectangle that holds every set pixel (may be larger than the tightest one).
    pub roi: PixelRect,
    /// `roi.w * roi.h` flags, row-major inside `roi`.
    pub bits: Vec<bool>,
}

impl Mask {
    /// A mask from a full-frame flag image (`width * height`, row-major). The roi is the
    /// tightest rectangle; an empty mask has an empty roi. `None` when the length is wrong.
    pub fn from_full(width: u32, height: u32, full: &[bool]) -> Option<Self> {
        if full.len() != width as usize * height as usize {
            return None;
        }
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0u32, 0u32);
        for (i, _) in full.iter().enumerate().filter(|(_, set)| **set) {
            let (x, y) = ((i % width as usize) as u32, (i / width as usize) as u32);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        }
        if x0 == u32::MAX {
            return Some(Self {
                frame_width: width,
                frame_height: height,
                roi: PixelRect::default(),
                bits: Vec::new(),
            });
        }
        let roi = PixelRect {
            x: x0,
            y: y0,
            w: x1 - x0 + 1,
            h: y1 - y0 + 1,
        };
        let mut bits = Vec::with_capacity(roi.w as usize * roi.h as usize);
        for y in roi.y..roi.y + roi.h {
            let row = y as usize * width as usize;
            bits.extend_from_slice(&full[row + roi.x as usize..row + (roi.x + roi.w) as usize]);
        }
        Some(Self {
            frame_width: width,
            frame_height: height,
            roi,
            bits,
        })
    }

    /// True when pixel `(x, y)` of the frame is in the mask.
    pub fn contains(&self, x: u32, y: u32) -> bool {
        let r = &self.roi;
        x >= r.x
            && y >= r.y
            && x < r.x + r.w
            && y < r.y + r.h
            && self.bits[((y - r.y) * r.w + (x - r.x)) as usize]
    }

    /// The frame pixels in the mask, row-major order, as `(x, y)`.
    pub fn pixels(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        let r = self.roi;
        self.bits
            .iter()
            .enumerate()
            .filter(|(_, set)| **set)
            .map(move |(i, _)| (r.x + i as u32 % r.w, r.y + i as u32 / r.w))
    }

    /// Number of pixels in the mask.
    pub fn count(&self) -> usize {
        self.bits.iter().filter(|set| **set).count()
    }
}

/// One detected instance.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Class index in the detector's label set.
    pub class_id: u32,
    /// Class name.
    pub class_name: String,
    /// Confidence in `0..=1`.
    pub score: f32,
    /// Box in frame pixels `[x0, y0, x1, y1]` (x1, y1 exclusive).
    pub bbox: [f32; 4],
    /// The instance's pixels.
    pub mask: Mask,
}

/// Errors from detectors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PerceptionError {
    /// A file the detector needs could not be read or is malformed; names the file.
    #[error("{path}: {what}")]
    File {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        what: String,
    },
    /// The frame cannot be used by this detector (wrong size, no depth...). Skip it.
    #[error("bad frame {seq}: {what}")]
    BadFrame {
        /// The frame's sequence number.
        seq: u64,
        /// What is wrong.
        what: String,
    },
    /// The detector could not be built (bad model, bad config, missing runtime).
    #[error("detector start-up: {0}")]
    Startup(String),
    /// Inference failed at run time.
    #[error("inference: {0}")]
    Inference(String),
}

/// An instance detector: RGB-D frame in, instances out.
pub trait Detector: Send {
    /// A short name for logs and reports (`model_free`, `mask_file`, `onnx:yolov8n-seg`).
    fn name(&self) -> &str;

    /// Detects instances in one frame. `&mut self` because inference sessions keep buffers.
    fn detect(&mut self, frame: &Frame) -> Result<Vec<Detection>, PerceptionError>;
}
