//! The frame type: colour, registered depth, intrinsics, timestamp and sequence number.

use std::time::Duration;

use serde::{Deserialize, Serialize};

/// Pinhole intrinsics of a camera in pixels (no distortion: RealSense colour streams are
/// rectified; the model is `u = fx * x / z + cx`, `v = fy * y / z + cy` in the optical frame,
/// x right, y down, z forward).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// Checks that the numbers describe a usable camera: positive size, finite positive focal
    /// lengths, finite principal point. Returns what is wrong, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.width == 0 || self.height == 0 {
            return Err(format!("image size {}x{} is empty", self.width, self.height));
        }
        for (name, value) in [("fx", self.fx), ("fy", self.fy)] {
            if !value.is_finite() || value <= 0.0 {
                return Err(format!("{name} = {value} is not a finite positive focal length"));
            }
        }
        for (name, value) in [("cx", self.cx), ("cy", self.cy)] {
            if !value.is_finite() {
                return Err(format!("{name} = {value} is not finite"));
            }
        }
        Ok(())
    }
}

/// An RGB8 image, row-major, 3 bytes a pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ColorImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height * 3` bytes, R G B.
    pub data: Vec<u8>,
}

/// A depth image, row-major, one u16 a pixel; 0 means no depth.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` depth values in units of `scale_m`.
    pub data: Vec<u16>,
    /// Metres per depth unit (RealSense "Depth Units"; 0.001 is 1 mm).
    pub scale_m: f32,
}

/// One RGB-D frame. Depth is registered to colour: same size, same intrinsics.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Sequence number, counting up from 0 for each camera (skipped frames use up a number).
    pub seq: u64,
    /// When the device took the frame (device clock, or the recording's stamp).
    pub device_time: Duration,
    /// The colour image.
    pub color: ColorImage,
    /// The depth image, registered to the colour image.
    pub depth: DepthImage,
    /// Intrinsics of the colour camera, which are also those of the registered depth.
    pub intrinsics: Intrinsics,
    /// Where the frame came from, for logs and for tools that read files beside a recording
    /// (a scene folder, `bag-file#message`); `None` for live devices and the simulator.
    pub source: Option<std::path::PathBuf>,
}

impl Frame {
    /// Checks that colour, depth and intrinsics agree in size, the depth scale is finite and
    /// positive, the intrinsics are valid and the buffers have the right length.
    pub fn validate(&self) -> Result<(), String> {
        self.intrinsics.validate()?;
        let (w, h) = (self.intrinsics.width, self.intrinsics.height);
        if self.color.width != w || self.color.height != h {
            return Err(format!(
                "colour image is {}x{} but the intrinsics are for {w}x{h}",
                self.color.width, self.color.height
            ));
        }
        if self.depth.width != w || self.depth.height != h {
            return Err(format!(
                "depth image is {}x{} but the intrinsics are for {w}x{h}",
                self.depth.width, self.depth.height
            ));
        }
        let n = w as usize * h as usize;
        if self.color.data.len() != n * 3 {
            return Err(format!(
                "colour buffer has {} bytes, expected {}",
                self.color.data.len(),
                n * 3
            ));
        }
        if self.depth.data.len() != n {
            return Err(format!(
                "depth buffer has {} values, expected {n}",
                self.depth.data.len()
            ));
        }
        if !self.depth.scale_m.is_finite() || self.depth.scale_m <= 0.0 {
            return Err(format!(
                "depth scale {} m is not finite and positive",
                self.depth.scale_m
            ));
        }
        Ok(())
    }
}
