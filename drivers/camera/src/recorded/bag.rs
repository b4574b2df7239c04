//! RealSense `.bag` recordings played as a camera.
//!
//! librealsense records a device as a ROS1 bag (read by [`super::rosbag`]) with these topics,
//! for device `d`, sensor `s` and stream `<Stream>_<i>` (`Depth_0`, `Color_0`):
//! - `/device_d/sensor_s/<Stream>_<i>/image/data`: `sensor_msgs/Image` (depth `mono16`/`16UC1`/`z16`,
//!   colour `rgb8`/`bgr8`/`rgba8`/`bgra8`);
//! - `/device_d/sensor_s/<Stream>_<i>/info/camera_info`: `sensor_msgs/CameraInfo` (`K` gives the
//!   pinhole intrinsics);
//! - `/device_d/sensor_s/<Stream>_<i>/tf/<g>`: `geometry_msgs/Transform`, the extrinsics *from*
//!   the reference stream of group `g` (the depth stream) *to* this stream, so the colour
//!   stream's tf is `color_from_depth` (points: `p_color = R p_depth + t`). librealsense's
//!   recorder writes `get_extrinsics(reference, stream)` there and its player composes
//!   `tf(to) * tf(from)^-1`, which this module does too;
//! - `/device_d/sensor_s/option/Depth Units/value`: `std_msgs/Float32`, metres per depth unit.
//!
//! [`RealSenseBag`] reads the whole file once when opened, checks the topics, message types,
//! sizes and encodings, and then decodes single images on demand. [`BagCamera`] plays it:
//! each depth image is paired with the colour image nearest in (header) time, the depth is
//! aligned to the colour camera ([`align_depth_to_color`]) and the frame is paced by a
//! [`Pacer`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::align::align_depth_to_color;
use super::pace::{Clock, Pace, Pacer, SystemClock};
use super::rosbag::{BagReader, Connection, MessageRef, ros_time};
use super::scenes::TransformJson;
use super::{depth_is_empty, format_error};
use crate::{Camera, CameraError, CameraStats, ColorImage, DepthImage, Frame, Intrinsics};

/// The topic of the depth scale option, below a sensor's prefix.
const DEPTH_UNITS_SUFFIX: &str = "/option/Depth Units/value";
/// Wrap gap used when a bag has a single depth frame.
const SINGLE_FRAME_GAP: Duration = Duration::from_millis(33);

/// Configuration of a [`BagCamera`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BagConfig {
    /// The `.bag` file.
    pub path: PathBuf,
    /// How fast to play (default: at the recorded rate).
    #[serde(default = "default_pace")]
    pub pace: Pace,
    /// Start again after the last frame instead of ending with [`CameraError::EndOfStream`].
    #[serde(default)]
    pub looping: bool,
}

fn default_pace() -> Pace {
    Pace::Recorded
}

/// Reads ROS1-serialised fields from a message, naming the field that is cut off.
struct RosCursor<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> RosCursor<'a> {
    fn new(data: &'a [u8]) -> Self {
        Self { data, pos: 0 }
    }

    fn take(&mut self, n: usize, field: &str) -> Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.data.len())
            .ok_or_else(|| {
                format!(
                    "field '{field}' ({n} bytes at message byte {}) runs past the message's {} bytes",
                    self.pos,
                    self.data.len()
                )
            })?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self, field: &str) -> Result<u8, String> {
        Ok(self.take(1, field)?[0])
    }

    fn u32(&mut self, field: &str) -> Result<u32, String> {
        let b = self.take(4, field)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn f32(&mut self, field: &str) -> Result<f32, String> {
        let b = self.take(4, field)?;
        Ok(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn f64(&mut self, field: &str) -> Result<f64, String> {
        let b = self.take(8, field)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(f64::from_le_bytes(a))
    }

    fn string(&mut self, field: &str) -> Result<String, String> {
        let n = self.u32(field)? as usize;
        let b = self.take(n, field)?;
        String::from_utf8(b.to_vec()).map_err(|_| format!("field '{field}' is not UTF-8"))
    }

    /// `std_msgs/Header`: seq, stamp, frame_id. Returns the stamp.
    fn header(&mut self) -> Result<Duration, String> {
        self.u32("header.seq")?;
        let sec = self.u32("header.stamp.sec")?;
        let nsec = self.u32("header.stamp.nsec")?;
        self.string("header.frame_id")?;
        Ok(ros_time(sec, nsec))
    }
}

/// The fixed part of a `sensor_msgs/Image` and where its pixels lie in the message.
#[derive(Debug, Clone)]
struct ImageMeta {
    stamp: Duration,
    width: u32,
    height: u32,
    encoding: String,
    big_endian: bool,
    step: u32,
    data_offset: usize,
    data_len: usize,
}

fn parse_image(data: &[u8]) -> Result<ImageMeta, String> {
    let mut c = RosCursor::new(data);
    let stamp = c.header()?;
    let height = c.u32("height")?;
    let width = c.u32("width")?;
    let encoding = c.string("encoding")?;
    let big_endian = c.u8("is_bigendian")? != 0;
    let step = c.u32("step")?;
    let data_len = c.u32("data")? as usize;
    let data_offset = c.pos;
    c.take(data_len, "data")?;
    Ok(ImageMeta {
        stamp,
        width,
        height,
        encoding,
        big_endian,
        step,
        data_offset,
        data_len,
    })
}

/// What a `sensor_msgs/CameraInfo` says: size, distortion and `K`.
#[derive(Debug, Clone)]
struct CameraInfoMsg {
    width: u32,
    height: u32,
    distortion_model: String,
    d: Vec<f64>,
    k: [f64; 9],
}

fn parse_camera_info(data: &[u8]) -> Result<CameraInfoMsg, String> {
    let mut c = RosCursor::new(data);
    c.header()?;
    let height = c.u32("height")?;
    let width = c.u32("width")?;
    let distortion_model = c.string("distortion_model")?;
    let n = c.u32("D")? as usize;
    if n > 64 {
        return Err(format!("field 'D' says {n} coefficients"));
    }
    let d = (0..n).map(|_| c.f64("D")).collect::<Result<Vec<_>, _>>()?;
    let mut k = [0.0; 9];
    for v in &mut k {
        *v = c.f64("K")?;
    }
    Ok(CameraInfoMsg {
        width,
        height,
        distortion_model,
        d,
        k,
    })
}

/// A `geometry_msgs/Transform`: translation and quaternion `[x, y, z, w]`.
fn parse_transform(data: &[u8]) -> Result<([f64; 3], [f64; 4]), String> {
    let mut c = RosCursor::new(data);
    let t = [
        c.f64("translation.x")?,
        c.f64("translation.y")?,
        c.f64("translation.z")?,
    ];
    let q = [
        c.f64("rotation.x")?,
        c.f64("rotation.y")?,
        c.f64("rotation.z")?,
        c.f64("rotation.w")?,
    ];
    Ok((t, q))
}

/// A tf as an isometry, checking that it is finite and the quaternion has unit length.
fn isometry(t: [f64; 3], q: [f64; 4]) -> Result<Isometry3<f64>, String> {
    TransformJson { t, q }.isometry()
}

const DEPTH_ENCODINGS: [&str; 3] = ["mono16", "16UC1", "z16"];
const COLOR_ENCODINGS: [&str; 4] = ["rgb8", "bgr8", "rgba8", "bgra8"];

/// Bytes a pixel for a supported encoding of the stream kind.
fn bytes_per_pixel(encoding: &str, depth: bool) -> Option<usize> {
    if depth {
        DEPTH_ENCODINGS
            .iter()
            .any(|e| e.eq_ignore_ascii_case(encoding))
            .then_some(2)
    } else {
        match encoding.to_ascii_lowercase().as_str() {
            "rgb8" | "bgr8" => Some(3),
            "rgba8" | "bgra8" => Some(4),
            _ => None,
        }
    }
}

/// One image message of a stream.
#[derive(Debug, Clone)]
struct ImageRef {
    msg: MessageRef,
    meta: ImageMeta,
}

/// Splits `/device_d/sensor_s/<Stream>_<i>/<rest>` into the stream prefix and the rest.
fn split_stream_topic(topic: &str) -> Option<(&str, &str)> {
    let mut seen = 0;
    for (i, ch) in topic.char_indices() {
        if ch == '/' {
            seen += 1;
            if seen == 4 {
                return Some((&topic[..i], &topic[i + 1..]));
            }
        }
    }
    None
}

/// The sensor prefix `/device_d/sensor_s` of a stream prefix.
fn sensor_prefix(stream: &str) -> &str {
    stream.rsplit_once('/').map(|(s, _)| s).unwrap_or(stream)
}

fn stream_kind(stream: &str) -> Option<bool> {
    let last = stream.rsplit('/').next()?;
    if last.starts_with("Depth_") {
        Some(true)
    } else if last.starts_with("Color_") {
        Some(false)
    } else {
        None
    }
}

/// Everything gathered while reading the bag.
#[derive(Debug, Default)]
struct Scan {
    images: BTreeMap<String, Vec<ImageRef>>,
    infos: BTreeMap<String, CameraInfoMsg>,
    tfs: BTreeMap<String, (u32, [f64; 3], [f64; 4])>,
    depth_units: BTreeMap<String, Vec<(Duration, f32)>>,
}

impl Scan {
    fn visit(
        &mut self,
        path: &Path,
        conn: &Connection,
        m: &MessageRef,
        data: &[u8],
    ) -> Result<(), CameraError> {
        let topic = conn.topic.as_str();
        let err = |what: String| {
            format_error(
                path,
                format!(
                    "topic {topic} ({}), message at record time {:?}: {what}",
                    conn.msg_type, m.time
                ),
            )
        };
        let expect_type = |want: &str| {
            if conn.msg_type == want {
                Ok(())
            } else {
                Err(err(format!("message type is {}, expected {want}", conn.msg_type)))
            }
        };
        if let Some(sensor) = topic.strip_suffix(DEPTH_UNITS_SUFFIX) {
            expect_type("std_msgs/Float32")?;
            let value = RosCursor::new(data).f32("data").map_err(err)?;
            self.depth_units
                .entry(sensor.to_string())
                .or_default()
                .push((m.time, value));
            return Ok(());
        }
        let Some((stream, rest)) = split_stream_topic(topic) else {
            return Ok(());
        };
        if stream_kind(stream).is_none() {
            return Ok(());
        }
        if rest == "image/data" {
            expect_type("sensor_msgs/Image")?;
            let meta = parse_image(data).map_err(err)?;
            self.images
                .entry(stream.to_string())
                .or_default()
                .push(ImageRef { msg: *m, meta });
        } else if rest == "info/camera_info" {
            expect_type("sensor_msgs/CameraInfo")?;
            let info = parse_camera_info(data).map_err(err)?;
            self.infos.entry(stream.to_string()).or_insert(info);
        } else if let Some(group) = rest.strip_prefix("tf/") {
            expect_type("geometry_msgs/Transform")?;
            let group: u32 = group
                .parse()
                .map_err(|_| err(format!("tf group {group:?} is not a number")))?;
            let (t, q) = parse_transform(data).map_err(err)?;
            self.tfs.entry(stream.to_string()).or_insert((group, t, q));
        }
        Ok(())
    }
}

/// A RealSense recording: the depth and colour streams, their intrinsics, the depth scale and
/// the depth-to-colour extrinsics, with images decoded on demand.
#[derive(Debug)]
pub struct RealSenseBag {
    reader: BagReader,
    depth_topic: String,
    color_topic: String,
    depth_intrinsics: Intrinsics,
    color_intrinsics: Intrinsics,
    depth_units: Vec<(Duration, f32)>,
    color_from_depth: Isometry3<f64>,
    depth: Vec<ImageRef>,
    color: Vec<ImageRef>,
    pairs: Vec<usize>,
}

impl RealSenseBag {
    /// Opens the bag at `path` and checks everything but the pixels.
    pub fn open(path: &Path) -> Result<Self, CameraError> {
        let mut scan = Scan::default();
        let reader = BagReader::open(path, |conn, m, data| scan.visit(path, conn, m, data))?;
        let pick = |depth: bool| -> Result<String, CameraError> {
            scan.images
                .keys()
                .find(|s| stream_kind(s) == Some(depth))
                .cloned()
                .ok_or_else(|| {
                    let name = if depth { "Depth" } else { "Color" };
                    format_error(
                        path,
                        format!(
                            "no {name} images: no topic /device_*/sensor_*/{name}_*/image/data with messages"
                        ),
                    )
                })
        };
        let depth_stream = pick(true)?;
        let color_stream = pick(false)?;
        let intrinsics = |stream: &str| -> Result<Intrinsics, CameraError> {
            let topic = format!("{stream}/info/camera_info");
            let info = scan
                .infos
                .get(stream)
                .ok_or_else(|| format_error(path, format!("topic {topic} missing: no intrinsics")))?;
            if info.d.iter().any(|&d| d != 0.0) {
                tracing::warn!(%topic, model = %info.distortion_model, d = ?info.d,
                    "non-zero distortion ignored: frames use the pinhole model");
            }
            let intr = Intrinsics {
                width: info.width,
                height: info.height,
                fx: info.k[0],
                fy: info.k[4],
                cx: info.k[2],
                cy: info.k[5],
            };
            intr.validate()
                .map_err(|e| format_error(path, format!("topic {topic}, field K: {e}")))?;
            Ok(intr)
        };
        let depth_intrinsics = intrinsics(&depth_stream)?;
        let color_intrinsics = intrinsics(&color_stream)?;
        let mut images =
            |stream: &str, intr: &Intrinsics, depth: bool| -> Result<Vec<ImageRef>, CameraError> {
                let topic = format!("{stream}/image/data");
                let list = scan.images.remove(stream).unwrap_or_default();
                for im in &list {
                    let err = |what: String| {
                        format_error(
                            path,
                            format!("topic {topic}, message at record time {:?}: {what}", im.msg.time),
                        )
                    };
                    let m = &im.meta;
                    let Some(bpp) = bytes_per_pixel(&m.encoding, depth) else {
                        let supported = if depth {
                            &DEPTH_ENCODINGS[..]
                        } else {
                            &COLOR_ENCODINGS[..]
                        };
                        return Err(err(format!(
                            "field 'encoding' is {:?}, supported: {}",
                            m.encoding,
                            supported.join(", ")
                        )));
                    };
                    if (m.width, m.height) != (intr.width, intr.height) {
                        return Err(err(format!(
                            "image is {}x{} but {stream}/info/camera_info says {}x{}",
                            m.width, m.height, intr.width, intr.height
                        )));
                    }
                    let row = m.width as usize * bpp;
                    let need = (m.step as usize) * (m.height as usize - 1) + row;
                    if (m.step as usize) < row || m.data_len < need {
                        return Err(err(format!(
                            "field 'step' = {} with {} data bytes does not hold {}x{} pixels of {bpp} bytes",
                            m.step, m.data_len, m.width, m.height
                        )));
                    }
                }
                Ok(list)
            };
        let depth = images(&depth_stream, &depth_intrinsics, true)?;
        let mut color = images(&color_stream, &color_intrinsics, false)?;
        color.sort_by_key(|c| c.meta.stamp);
        let units_topic = format!("{}{DEPTH_UNITS_SUFFIX}", sensor_prefix(&depth_stream));
        let depth_units = scan
            .depth_units
            .remove(sensor_prefix(&depth_stream))
            .ok_or_else(|| format_error(path, format!("topic {units_topic} missing: no depth scale")))?;
        for &(_, u) in &depth_units {
            if !(u.is_finite() && u > 0.0 && u < 1.0) {
                return Err(format_error(
                    path,
                    format!("topic {units_topic}, field data: depth units {u} m is not in (0, 1)"),
                ));
            }
        }
        let color_tf_topic = format!("{color_stream}/tf/*");
        let &(color_group, ct, cq) = scan.tfs.get(&color_stream).ok_or_else(|| {
            format_error(
                path,
                format!("topic {color_tf_topic} missing: no depth-to-colour extrinsics"),
            )
        })?;
        let color_from_ref = isometry(ct, cq)
            .map_err(|e| format_error(path, format!("topic {color_stream}/tf/{color_group}: {e}")))?;
        let depth_from_ref = match scan.tfs.get(&depth_stream) {
            Some(&(group, t, q)) => {
                if group != color_group {
                    return Err(format_error(
                        path,
                        format!(
                            "extrinsics of {depth_stream} are in group {group} and of {color_stream} in \
                             group {color_group}: no common reference"
                        ),
                    ));
                }
                isometry(t, q)
                    .map_err(|e| format_error(path, format!("topic {depth_stream}/tf/{group}: {e}")))?
            }
            None => {
                tracing::warn!(stream = %depth_stream, "no tf for the depth stream: taking it as the reference");
                Isometry3::identity()
            }
        };
        let color_from_depth = color_from_ref * depth_from_ref.inverse();
        let pairs = depth.iter().map(|d| nearest(&color, d.meta.stamp)).collect();
        tracing::info!(path = %path.display(), depth = depth.len(), color = color.len(), "RealSense bag opened");
        Ok(Self {
            reader,
            depth_topic: format!("{depth_stream}/image/data"),
            color_topic: format!("{color_stream}/image/data"),
            depth_intrinsics,
            color_intrinsics,
            depth_units,
            color_from_depth,
            depth,
            color,
            pairs,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        self.reader.path()
    }

    /// The depth image topic played.
    pub fn depth_topic(&self) -> &str {
        &self.depth_topic
    }

    /// The colour image topic played.
    pub fn color_topic(&self) -> &str {
        &self.color_topic
    }

    /// Intrinsics of the depth camera.
    pub fn depth_intrinsics(&self) -> Intrinsics {
        self.depth_intrinsics
    }

    /// Intrinsics of the colour camera (also those of the aligned frames).
    pub fn color_intrinsics(&self) -> Intrinsics {
        self.color_intrinsics
    }

    /// Metres per depth unit, as first recorded.
    pub fn depth_scale_m(&self) -> f32 {
        self.depth_units.first().map(|&(_, u)| u).unwrap_or(0.001)
    }

    /// The extrinsics taking points from the depth camera's optical frame to the colour camera's.
    pub fn color_from_depth(&self) -> Isometry3<f64> {
        self.color_from_depth
    }

    /// Number of depth images (frames).
    pub fn depth_count(&self) -> usize {
        self.depth.len()
    }

    /// Number of colour images.
    pub fn color_count(&self) -> usize {
        self.color.len()
    }

    /// Header stamps (device clock) of the depth images, in file order.
    pub fn depth_stamps(&self) -> Vec<Duration> {
        self.depth.iter().map(|d| d.meta.stamp).collect()
    }

    /// Header stamps of the colour images, sorted.
    pub fn color_stamps(&self) -> Vec<Duration> {
        self.color.iter().map(|c| c.meta.stamp).collect()
    }

    /// The colour image paired with depth image `i`: the one nearest in header time.
    pub fn color_for_depth(&self, i: usize) -> Option<usize> {
        self.pairs.get(i).copied()
    }

    /// The depth scale in force for depth image `i`: the last Depth Units value recorded
    /// before it.
    fn scale_for(&self, msg_time: Duration) -> f32 {
        self.depth_units
            .iter()
            .rev()
            .find(|&&(t, _)| t <= msg_time)
            .or(self.depth_units.first())
            .map(|&(_, u)| u)
            .unwrap_or(0.001)
    }

    fn pixels(&mut self, im: &ImageRef, topic: &str) -> Result<Vec<u8>, CameraError> {
        let m = &im.meta;
        let data = self.reader.message(&im.msg)?;
        if let Some(d) = data.get(m.data_offset..m.data_offset + m.data_len) {
            return Ok(d.to_vec());
        }
        Err(format_error(
            self.reader.path(),
            format!("topic {topic}: image data cut off"),
        ))
    }

    /// Depth image `i` as recorded (in the depth camera, not aligned).
    pub fn read_depth(&mut self, i: usize) -> Result<DepthImage, CameraError> {
        let im = self.depth.get(i).cloned().ok_or_else(|| {
            format_error(
                self.reader.path(),
                format!("no depth image {i} ({} in the bag)", self.depth.len()),
            )
        })?;
        let topic = self.depth_topic.clone();
        let bytes = self.pixels(&im, &topic)?;
        let m = &im.meta;
        let (w, h, step) = (m.width as usize, m.height as usize, m.step as usize);
        let mut data = Vec::with_capacity(w * h);
        for row in 0..h {
            let line = &bytes[row * step..row * step + w * 2];
            data.extend(line.chunks_exact(2).map(|b| {
                if m.big_endian {
                    u16::from_be_bytes([b[0], b[1]])
                } else {
                    u16::from_le_bytes([b[0], b[1]])
                }
            }));
        }
        Ok(DepthImage {
            width: m.width,
            height: m.height,
            data,
            scale_m: self.scale_for(im.msg.time),
        })
    }

    /// Colour image `i` (in sorted stamp order) as RGB8.
    pub fn read_color(&mut self, i: usize) -> Result<ColorImage, CameraError> {
        let im = self.color.get(i).cloned().ok_or_else(|| {
            format_error(
                self.reader.path(),
                format!("no colour image {i} ({} in the bag)", self.color.len()),
            )
        })?;
        let topic = self.color_topic.clone();
        let bytes = self.pixels(&im, &topic)?;
        let m = &im.meta;
        let enc = m.encoding.to_ascii_lowercase();
        // The encoding was checked when the bag was opened.
        let bpp = bytes_per_pixel(&enc, false).unwrap_or(3);
        let swap = enc.starts_with("bgr");
        let (w, h, step) = (m.width as usize, m.height as usize, m.step as usize);
        let mut data = Vec::with_capacity(w * h * 3);
        for row in 0..h {
            let line = &bytes[row * step..row * step + w * bpp];
            for px in line.chunks_exact(bpp) {
                if swap {
                    data.extend_from_slice(&[px[2], px[1], px[0]]);
                } else {
                    data.extend_from_slice(&px[..3]);
                }
            }
        }
        Ok(ColorImage {
            width: m.width,
            height: m.height,
            data,
        })
    }

    /// Frame `i`: depth image `i` aligned to its paired colour image. `seq` and `device_time`
    /// go into the frame; its source is `<bag path>#<i>`.
    pub fn read_frame(&mut self, i: usize, seq: u64, device_time: Duration) -> Result<Frame, CameraError> {
        let bad = |what: String| CameraError::BadFrame { seq, what };
        let depth = self.read_depth(i)?;
        if depth_is_empty(&depth.data) {
            return Err(bad(format!(
                "{} message {i}: depth is zero everywhere",
                self.depth_topic
            )));
        }
        let ci = self
            .color_for_depth(i)
            .ok_or_else(|| bad(format!("no colour image to pair with depth image {i}")))?;
        let color = self.read_color(ci)?;
        let aligned = align_depth_to_color(
            &depth,
            &self.depth_intrinsics,
            &self.color_intrinsics,
            &self.color_from_depth,
        )
        .map_err(|e| bad(format!("{} message {i}: {e}", self.depth_topic)))?;
        if depth_is_empty(&aligned.data) {
            return Err(bad(format!(
                "{} message {i}: no depth pixel lands in the colour image",
                self.depth_topic
            )));
        }
        let frame = Frame {
            seq,
            device_time,
            color,
            depth: aligned,
            intrinsics: self.color_intrinsics,
            source: Some(PathBuf::from(format!("{}#{i}", self.reader.path().display()))),
        };
        frame.validate().map_err(bad)?;
        Ok(frame)
    }
}

/// Index of the image in `sorted` (by stamp) nearest to `stamp`; 0 when the list is empty
/// (the caller has checked it is not).
fn nearest(sorted: &[ImageRef], stamp: Duration) -> usize {
    let i = sorted.partition_point(|c| c.meta.stamp < stamp);
    let dist = |j: usize| sorted[j].meta.stamp.abs_diff(stamp);
    match (i.checked_sub(1), (i < sorted.len()).then_some(i)) {
        (Some(a), Some(b)) => {
            if dist(a) <= dist(b) {
                a
            } else {
                b
            }
        }
        (Some(a), None) => a,
        (None, Some(b)) => b,
        (None, None) => 0,
    }
}

/// Where playback stands.
#[derive(Debug)]
struct Cursor {
    next: usize,
    seq: u64,
    loops: u32,
    ended: bool,
    pacer: Pacer,
}

/// A RealSense `.bag` played as an RGB-D camera (see the module docs).
///
/// Frame `k` is depth image `k` (file order) aligned to the colour image nearest to it in
/// header time. `device_time` is the depth image's header stamp (the device clock); a looping
/// stream adds one recording length (plus one mean frame gap) a loop, so it never goes back.
/// [`Pace::Recorded`] keeps the gaps between the depth stamps. `source` is `<bag>#<k>`.
/// An image that cannot be used (depth zero everywhere, nothing landing in the colour image)
/// is returned as [`CameraError::BadFrame`] and counted in [`CameraStats::skipped`].
#[derive(Debug)]
pub struct BagCamera {
    // Held while one frame is read and aligned (file reads and the chunk cache need it).
    bag: Mutex<RealSenseBag>,
    intrinsics: Intrinsics,
    stamps: Vec<Duration>,
    loop_period: Duration,
    looping: bool,
    clock: Arc<dyn Clock>,
    // Held only to pick the next frame and its due time, never while sleeping or decoding.
    cursor: Mutex<Cursor>,
    delivered: AtomicU64,
    skipped: AtomicU64,
}

impl BagCamera {
    /// Opens the bag of `config` on the system clock.
    pub fn open(config: &BagConfig) -> Result<Self, CameraError> {
        Self::open_with_clock(config, Arc::new(SystemClock::new()))
    }

    /// Opens the bag of `config`, pacing on `clock`.
    pub fn open_with_clock(config: &BagConfig, clock: Arc<dyn Clock>) -> Result<Self, CameraError> {
        config.pace.validate().map_err(CameraError::Config)?;
        let bag = RealSenseBag::open(&config.path)?;
        let stamps = bag.depth_stamps();
        let gap = match (stamps.first(), stamps.last()) {
            (Some(&a), Some(&b)) if stamps.len() > 1 && b > a => (b - a) / (stamps.len() as u32 - 1),
            _ => SINGLE_FRAME_GAP,
        };
        let span = match (stamps.first(), stamps.last()) {
            (Some(&a), Some(&b)) if b > a => b - a,
            _ => Duration::ZERO,
        };
        Ok(Self {
            intrinsics: bag.color_intrinsics(),
            bag: Mutex::new(bag),
            stamps,
            loop_period: span + gap,
            looping: config.looping,
            clock,
            cursor: Mutex::new(Cursor {
                next: 0,
                seq: 0,
                loops: 0,
                ended: false,
                pacer: Pacer::new(config.pace, gap),
            }),
            delivered: AtomicU64::new(0),
            skipped: AtomicU64::new(0),
        })
    }

    fn cursor(&self) -> MutexGuard<'_, Cursor> {
        // Plain data, consistent after every statement: a poisoned lock is still usable.
        self.cursor.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl Camera for BagCamera {
    fn capture(&self) -> Result<Frame, CameraError> {
        let (index, seq, due, device_time) = {
            let mut c = self.cursor();
            if c.ended {
                return Err(CameraError::EndOfStream);
            }
            if c.next >= self.stamps.len() {
                if !self.looping || self.stamps.is_empty() {
                    c.ended = true;
                    return Err(CameraError::EndOfStream);
                }
                c.next = 0;
                c.loops += 1;
            }
            let index = c.next;
            let seq = c.seq;
            c.next += 1;
            c.seq += 1;
            let stamp = self.stamps[index];
            let due = c.pacer.next_due(self.clock.now(), stamp);
            (index, seq, due, stamp + self.loop_period * c.loops)
        };
        self.clock.sleep_until(due);
        let result = {
            let mut bag = self.bag.lock().unwrap_or_else(|p| p.into_inner());
            bag.read_frame(index, seq, device_time)
        };
        match result {
            Ok(frame) => {
                self.delivered.fetch_add(1, Ordering::Relaxed);
                Ok(frame)
            }
            Err(e) => {
                self.skipped.fetch_add(1, Ordering::Relaxed);
                let what = match e {
                    CameraError::BadFrame { what, .. } => what,
                    other => other.to_string(),
                };
                tracing::warn!(seq, %what, "bag frame skipped");
                Err(CameraError::BadFrame { seq, what })
            }
        }
    }

    fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    fn stats(&self) -> CameraStats {
        CameraStats {
            delivered: self.delivered.load(Ordering::Relaxed),
            skipped: self.skipped.load(Ordering::Relaxed),
        }
    }
}
