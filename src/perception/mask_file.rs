//! A detector that reads ground-truth instance masks from a label image on disk.
//!
//! The label image is `instance_label.png`: one 8- or 16-bit grayscale value a pixel, 0 for
//! background and `k` for instance `k`. Class names come from `instances.json` beside it when
//! that file is there (an array of `{"instance": k, "class_id": c, "class_name": "..."}`, other
//! fields ignored), otherwise every instance is class 0, `"object"`. Every detection scores 1.0:
//! these are annotations, not guesses.
//!
//! The label image is found either at a fixed path ([`MaskFileDetector::fixed`]) or beside each
//! frame ([`MaskFileDetector::beside_frame`]): for recorded scenes `Frame::source` is the scene
//! folder, and the detector looks for `instance_label.png` in it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use pickcell_camera::Frame;
use serde::{Deserialize, Serialize};

use super::{Detection, Detector, Mask, PerceptionError, PixelRect};

/// File name of the label image inside a scene folder.
pub const INSTANCE_LABEL_FILE: &str = "instance_label.png";
/// File name of the instance → class table beside the label image.
pub const INSTANCES_FILE: &str = "instances.json";
/// Class name given to instances when no `instances.json` names them.
pub const DEFAULT_CLASS_NAME: &str = "object";

/// A decoded instance label image: one label a pixel, row-major, 0 = background.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` labels.
    pub labels: Vec<u16>,
}

/// The class of one annotated instance, as `instances.json` gives it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InstanceClass {
    /// Class index in the data set's label set.
    pub class_id: u32,
    /// Class name.
    pub class_name: String,
}

#[derive(Debug, Deserialize)]
struct InstanceEntry {
    instance: u16,
    #[serde(default)]
    class_id: u32,
    class_name: String,
}

fn file_error(path: &Path, what: impl Into<String>) -> PerceptionError {
    PerceptionError::File {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

/// Reads an 8- or 16-bit grayscale PNG label image.
///
/// # Errors
/// [`PerceptionError::File`] naming `path` when it cannot be opened, is not a PNG, or is not an
/// 8- or 16-bit single-channel image.
pub fn read_label_image(path: &Path) -> Result<LabelImage, PerceptionError> {
    let file = std::fs::File::open(path).map_err(|e| file_error(path, format!("cannot open: {e}")))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder
        .read_info()
        .map_err(|e| file_error(path, format!("not a readable PNG: {e}")))?;
    let (color, depth) = reader.output_color_type();
    if color != png::ColorType::Grayscale || !matches!(depth, png::BitDepth::Eight | png::BitDepth::Sixteen) {
        return Err(file_error(
            path,
            format!("label image must be 8- or 16-bit grayscale, found {color:?} at {depth:?}"),
        ));
    }
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| file_error(path, format!("cannot decode PNG data: {e}")))?;
    let (width, height) = (info.width, info.height);
    let mut labels = Vec::with_capacity(width as usize * height as usize);
    for row in buf.chunks_exact(info.line_size).take(height as usize) {
        match depth {
            png::BitDepth::Sixteen => labels.extend(
                row.chunks_exact(2)
                    .take(width as usize)
                    .map(|b| u16::from_be_bytes([b[0], b[1]])),
            ),
            _ => labels.extend(row.iter().take(width as usize).map(|&b| u16::from(b))),
        }
    }
    if labels.len() != width as usize * height as usize {
        return Err(file_error(path, "PNG data is shorter than its header says"));
    }
    Ok(LabelImage {
        width,
        height,
        labels,
    })
}

/// Reads `instances.json`: an array of objects with `instance` (the label value), `class_name`
/// and optionally `class_id` (0 when missing); other fields are ignored.
///
/// # Errors
/// [`PerceptionError::File`] naming `path` when it cannot be read, is not such an array, or
/// names an instance twice.
pub fn read_instance_classes(path: &Path) -> Result<BTreeMap<u16, InstanceClass>, PerceptionError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_error(path, format!("cannot read: {e}")))?;
    let entries: Vec<InstanceEntry> =
        serde_json::from_str(&text).map_err(|e| file_error(path, format!("bad instance table: {e}")))?;
    let mut classes = BTreeMap::new();
    for entry in entries {
        if entry.instance == 0 {
            return Err(file_error(
                path,
                "instance 0 is the background and cannot have a class",
            ));
        }
        let class = InstanceClass {
            class_id: entry.class_id,
            class_name: entry.class_name,
        };
        if classes.insert(entry.instance, class).is_some() {
            return Err(file_error(
                path,
                format!("instance {} is listed twice", entry.instance),
            ));
        }
    }
    Ok(classes)
}

/// One mask per non-zero label in `image`, in ascending label order, each with the tightest
/// roi. Labels that do not occur get no mask. Only whole rows inside `height` are read, so a
/// buffer of the wrong length cannot make this panic.
pub fn masks_from_labels(image: &LabelImage) -> Vec<(u16, Mask)> {
    let w = image.width as usize;
    if w == 0 {
        return Vec::new();
    }
    let rows = (image.labels.len() / w).min(image.height as usize);
    let labels = &image.labels[..rows * w];
    // Bounding boxes per label value: (x0, y0, x1, y1) inclusive; x0 == u32::MAX when unused.
    let top = labels.iter().copied().max().unwrap_or(0);
    let mut boxes = vec![(u32::MAX, u32::MAX, 0u32, 0u32); usize::from(top) + 1];
    for (y, row) in labels.chunks_exact(w).enumerate() {
        for (x, &label) in row.iter().enumerate() {
            if label != 0 {
                let (x, y) = (x as u32, y as u32);
                let b = &mut boxes[usize::from(label)];
                b.0 = b.0.min(x);
                b.1 = b.1.min(y);
                b.2 = b.2.max(x);
                b.3 = b.3.max(y);
            }
        }
    }
    boxes
        .into_iter()
        .enumerate()
        .skip(1)
        .filter(|(_, b)| b.0 != u32::MAX)
        .map(|(label, (x0, y0, x1, y1))| {
            let label = label as u16;
            let roi = PixelRect {
                x: x0,
                y: y0,
                w: x1 - x0 + 1,
                h: y1 - y0 + 1,
            };
            let mut bits = Vec::with_capacity(roi.w as usize * roi.h as usize);
            for y in roi.y..roi.y + roi.h {
                let row = y as usize * w;
                bits.extend(
                    labels[row + roi.x as usize..row + (roi.x + roi.w) as usize]
                        .iter()
                        .map(|&l| l == label),
                );
            }
            let mask = Mask {
                frame_width: image.width,
                frame_height: image.height,
                roi,
                bits,
            };
            (label, mask)
        })
        .collect()
}

/// The pixel box `[x0, y0, x1, y1]` (x1, y1 exclusive) of a mask's roi.
pub(crate) fn bbox_of(mask: &Mask) -> [f32; 4] {
    let r = mask.roi;
    [r.x as f32, r.y as f32, (r.x + r.w) as f32, (r.y + r.h) as f32]
}

/// A loaded annotation: the detections of one label image, ready to hand out.
#[derive(Debug, Clone)]
struct Annotation {
    label_path: PathBuf,
    width: u32,
    height: u32,
    detections: Vec<Detection>,
}

impl Annotation {
    fn load(label_path: &Path) -> Result<Self, PerceptionError> {
        let image = read_label_image(label_path)?;
        let table = label_path.with_file_name(INSTANCES_FILE);
        let classes = if table.is_file() {
            read_instance_classes(&table)?
        } else {
            BTreeMap::new()
        };
        let detections = masks_from_labels(&image)
            .into_iter()
            .map(|(label, mask)| {
                let class = classes.get(&label);
                if class.is_none() && !classes.is_empty() {
                    tracing::warn!(
                        file = %table.display(),
                        instance = label,
                        "instance in the label image has no class; calling it \"object\""
                    );
                }
                Detection {
                    class_id: class.map_or(0, |c| c.class_id),
                    class_name: class.map_or_else(|| DEFAULT_CLASS_NAME.to_owned(), |c| c.class_name.clone()),
                    score: 1.0,
                    bbox: bbox_of(&mask),
                    mask,
                }
            })
            .collect();
        Ok(Self {
            label_path: label_path.to_path_buf(),
            width: image.width,
            height: image.height,
            detections,
        })
    }

    fn for_frame(&self, frame: &Frame) -> Result<Vec<Detection>, PerceptionError> {
        let (fw, fh) = (frame.intrinsics.width, frame.intrinsics.height);
        if (self.width, self.height) != (fw, fh) {
            return Err(file_error(
                &self.label_path,
                format!(
                    "label image is {}x{} but frame {} is {fw}x{fh}",
                    self.width, self.height, frame.seq
                ),
            ));
        }
        Ok(self.detections.clone())
    }
}

/// Configuration of a [`MaskFileDetector`] (a `[detector]` table with `kind = "mask_file"`
/// in the daemon's config, for example).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaskFileConfig {
    /// The label image used for every frame; absent: `instance_label.png` beside each frame.
    pub label_path: Option<PathBuf>,
}

/// Where a [`MaskFileDetector`] finds its label image.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum MaskSource {
    /// One label image for every frame.
    Fixed(PathBuf),
    /// `instance_label.png` in the frame's source folder (or beside the source file).
    BesideFrame,
}

/// Ground-truth detector: instance masks from a label image, class names from `instances.json`.
///
/// ```no_run
/// use pickcell::perception::mask_file::MaskFileDetector;
/// let detector = MaskFileDetector::fixed("scene/instance_label.png")?;
/// # Ok::<(), pickcell::perception::PerceptionError>(())
/// ```
#[derive(Debug)]
pub struct MaskFileDetector {
    source: MaskSource,
    /// The last annotation loaded; for [`MaskSource::BesideFrame`] it is reloaded when a frame
    /// comes from another folder.
    cached: Option<Annotation>,
}

impl MaskFileDetector {
    /// A detector that uses the label image at `path` for every frame. Reads it (and
    /// `instances.json` beside it, when present) now.
    ///
    /// # Errors
    /// [`PerceptionError::File`] naming the file that is missing or malformed.
    pub fn fixed(path: impl Into<PathBuf>) -> Result<Self, PerceptionError> {
        let path = path.into();
        let annotation = Annotation::load(&path)?;
        Ok(Self {
            source: MaskSource::Fixed(path),
            cached: Some(annotation),
        })
    }

    /// A detector that reads `instance_label.png` from each frame's source folder: when
    /// `Frame::source` is a folder, the file is inside it; when it is a file (or `file#item`),
    /// the file is beside it.
    pub fn beside_frame() -> Self {
        Self {
            source: MaskSource::BesideFrame,
            cached: None,
        }
    }

    /// The detector `config` describes: [`Self::fixed`] with its `label_path`, else
    /// [`Self::beside_frame`].
    ///
    /// # Errors
    /// As [`Self::fixed`].
    pub fn from_config(config: &MaskFileConfig) -> Result<Self, PerceptionError> {
        match &config.label_path {
            Some(path) => Self::fixed(path.clone()),
            None => Ok(Self::beside_frame()),
        }
    }

    /// Where this detector finds its label image.
    pub fn source(&self) -> &MaskSource {
        &self.source
    }

    /// The label image that belongs beside a frame from `source` (see [`Self::beside_frame`]).
    pub fn label_path_beside(source: &Path) -> PathBuf {
        if source.is_dir() {
            return source.join(INSTANCE_LABEL_FILE);
        }
        // A bag message is named `file.bag#message`; the folder is that of the file.
        let text = source.to_string_lossy();
        let file = text.split_once('#').map_or(text.as_ref(), |(file, _)| file);
        Path::new(file)
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join(INSTANCE_LABEL_FILE)
    }
}

impl Detector for MaskFileDetector {
    fn name(&self) -> &str {
        "mask_file"
    }

    fn detect(&mut self, frame: &Frame) -> Result<Vec<Detection>, PerceptionError> {
        if let MaskSource::BesideFrame = self.source {
            let source = frame.source.as_deref().ok_or_else(|| PerceptionError::BadFrame {
                seq: frame.seq,
                what: "frame has no source folder to find instance_label.png in".to_owned(),
            })?;
            let path = Self::label_path_beside(source);
            if self.cached.as_ref().is_none_or(|a| a.label_path != path) {
                self.cached = Some(Annotation::load(&path)?);
            }
        }
        match &self.cached {
            Some(annotation) => annotation.for_frame(frame),
            None => Err(PerceptionError::Startup(
                "mask file detector holds no annotation".to_owned(),
            )),
        }
    }
}
