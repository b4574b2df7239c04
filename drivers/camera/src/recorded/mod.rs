//! Recorded RGB-D streams played back as [`Camera`](crate::Camera)s.
//!
//! Two backends live here:
//! - [`ScenesCamera`] plays scene folders (`color.png`, `depth.png`, `camera.json`, optionally
//!   `instance_label.png`), one scene a frame, in sorted order;
//! - [`BagCamera`] plays a RealSense `.bag` (ROS1 bag format 2.0 as librealsense writes it),
//!   pairing each depth image with the colour image nearest in time and aligning the depth to
//!   the colour camera the way `rs2::align` does ([`align_depth_to_color`]).
//!
//! Both are paced by a [`Pacer`] on an injectable [`Clock`], so tests run on a [`ManualClock`]
//! and never sleep. The modules below are the parts: [`rosbag`] reads bag records and chunks,
//! [`bag`] decodes the RealSense topics, [`align`] is the pure alignment maths, [`pace`] the
//! playback schedule, [`scenes`] the scene folders, and `png_io` reads the PNG files.
//!
//! The configs ([`ScenesConfig`], [`BagConfig`]) refuse unknown keys and fit a `kind`-tagged
//! enum, as in this TOML:
//!
//! ```toml
//! [camera]
//! kind = "bag"                       # ScenesConfig: kind = "scenes", path, fps, looping
//! path = "data/rgbd/d435-office-bag/single_depth_color_640x480.bag"
//! pace = "recorded"                  # or "max", or { fps = 15.0 }
//! looping = true
//! ```

pub mod align;
pub mod bag;
pub mod pace;
mod png_io;
pub mod rosbag;
pub mod scenes;

pub use align::align_depth_to_color;
pub use bag::{BagCamera, BagConfig, RealSenseBag};
pub use pace::{Clock, ManualClock, Pace, Pacer, SystemClock};
pub use scenes::{SceneCameraJson, ScenesCamera, ScenesConfig, TransformJson};

use std::path::Path;

use crate::CameraError;

/// A [`CameraError::Format`] for `path`.
pub(crate) fn format_error(path: &Path, what: impl Into<String>) -> CameraError {
    CameraError::Format {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

/// A [`CameraError::Io`] for `path`.
pub(crate) fn io_error(path: &Path, source: std::io::Error) -> CameraError {
    CameraError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// True when every depth value is 0 (no depth at all): such a frame is skipped as bad.
pub(crate) fn depth_is_empty(data: &[u16]) -> bool {
    data.iter().all(|&d| d == 0)
}
