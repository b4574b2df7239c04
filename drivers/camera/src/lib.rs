//! RGB-D cameras for pickcell: the [`Camera`] trait, the [`Frame`] it yields, and its backends.
//!
//! A frame holds an RGB8 colour image and a u16 depth image that is registered to the colour
//! image (same size, same intrinsics), the depth scale in metres per unit, the colour camera's
//! pinhole intrinsics, the device timestamp and a sequence number. Backends that read streams
//! whose depth is not aligned to colour (a RealSense `.bag`) align it before returning the frame.

mod frame;
pub mod recorded;
pub mod shared_data;
pub mod sim;

pub use frame::{ColorImage, DepthImage, Frame, Intrinsics};

use std::path::PathBuf;
use std::time::Duration;

/// Errors from cameras and recorded streams.
///
/// Every variant that comes from a file names it; a [`CameraError::BadFrame`] is one frame that
/// could not be used (a stream goes on past it), the others end the stream or stop start-up.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CameraError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A file was read but its content is wrong (bad PNG, bad JSON, bad bag record...).
    #[error("{path}: {what}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the field or record.
        what: String,
    },
    /// One frame of a stream is unusable; the stream goes on with the next one.
    #[error("frame {seq} skipped: {what}")]
    BadFrame {
        /// Sequence number of the skipped frame.
        seq: u64,
        /// Why it was skipped.
        what: String,
    },
    /// The configuration of a backend is invalid.
    #[error("camera config: {0}")]
    Config(String),
    /// A stream that does not loop has no more frames.
    #[error("end of stream")]
    EndOfStream,
    /// The device did not deliver a frame in time.
    #[error("no frame within {after:?}")]
    Timeout {
        /// How long we waited.
        after: Duration,
    },
}

/// Counters a camera keeps while it runs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CameraStats {
    /// Frames returned to the caller.
    pub delivered: u64,
    /// Frames skipped because they were unusable.
    pub skipped: u64,
}

/// An RGB-D camera. One capture thread owns it and calls [`Camera::capture`] in a loop.
pub trait Camera: Send + Sync {
    /// Blocks until the next frame is ready and returns it.
    ///
    /// Returns [`CameraError::BadFrame`] for a frame that was skipped (the next call goes on),
    /// [`CameraError::EndOfStream`] when a finite stream is done.
    fn capture(&self) -> Result<Frame, CameraError>;

    /// The intrinsics of the frames this camera returns (colour camera, depth registered to it).
    fn intrinsics(&self) -> Intrinsics;

    /// Counters since the camera was built.
    fn stats(&self) -> CameraStats;
}
