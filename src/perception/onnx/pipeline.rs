//! From raw output tensors to [`Detection`]s: recognising the model's output layout from the
//! output names and shapes, and the post-processing that decodes, suppresses, maps boxes back to
//! the frame and assembles masks. Pure functions on borrowed tensors, no runtime.

use crate::perception::{Detection, Mask, PixelRect};

use super::config::LayoutChoice;
use super::letterbox::InputTransform;
use super::masks::{ProtoLayout, Protos, assemble_mask, pixel_range};
use super::yolact::{self, YolactParams, YolactTensors};
use super::yolo::{self, Candidate, YoloShape};

/// A borrowed output tensor.
#[derive(Debug, Clone, Copy)]
pub struct TensorView<'a> {
    /// Dimensions.
    pub shape: &'a [usize],
    /// Values, row-major.
    pub data: &'a [f32],
}

/// How a model's outputs are read (indices are positions in the session's output list).
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum ModelLayout {
    /// YOLOv8/YOLO11-seg.
    YoloSeg {
        /// Index of `output0`.
        detections: usize,
        /// Index of the prototypes `[1, nm, h, w]`.
        protos: usize,
        /// Shape of `output0`.
        shape: YoloShape,
        /// Prototype rows.
        proto_height: usize,
        /// Prototype columns.
        proto_width: usize,
    },
    /// Detection-only YOLOv8.
    YoloDet {
        /// Index of `output0`.
        detections: usize,
        /// Shape of `output0`.
        shape: YoloShape,
    },
    /// YOLACT / YOLACT-Edge.
    Yolact {
        /// Index of `loc` (offsets) or `boxes` (decoded, when `priors` is `None`).
        loc: usize,
        /// Index of `conf`.
        conf: usize,
        /// Index of the mask coefficients.
        coeffs: usize,
        /// Index of `proto`.
        proto: usize,
        /// Index of `priors`, when the model outputs them.
        priors: Option<usize>,
        /// Number of priors.
        num_priors: usize,
        /// Columns of `conf` (classes + background).
        num_conf: usize,
        /// Mask coefficients per prior.
        num_coeffs: usize,
        /// Prototype rows.
        proto_height: usize,
        /// Prototype columns.
        proto_width: usize,
        /// Prototype memory order.
        proto_layout: ProtoLayout,
    },
}

impl ModelLayout {
    /// Number of classes (without YOLACT's background).
    pub fn num_classes(&self) -> usize {
        match self {
            Self::YoloSeg { shape, .. } | Self::YoloDet { shape, .. } => shape.num_classes,
            Self::Yolact { num_conf, .. } => num_conf - 1,
        }
    }

    /// `yolo_seg`, `yolo_det` or `yolact`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::YoloSeg { .. } => "yolo_seg",
            Self::YoloDet { .. } => "yolo_det",
            Self::Yolact { .. } => "yolact",
        }
    }

    /// Whether the model yields instance masks (else masks are the boxes' pixels).
    pub fn has_masks(&self) -> bool {
        !matches!(self, Self::YoloDet { .. })
    }
}

fn describe(outputs: &[(String, Vec<usize>)]) -> String {
    outputs
        .iter()
        .map(|(n, s)| format!("{n} {s:?}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Recognises the layout from the outputs' names and (concrete) shapes. The error lists every
/// output found.
pub fn detect_layout(outputs: &[(String, Vec<usize>)], choice: LayoutChoice) -> Result<ModelLayout, String> {
    let found = || format!("outputs found: {}", describe(outputs));
    let yolo = || -> Option<ModelLayout> {
        let det = outputs
            .iter()
            .position(|(_, s)| s.len() == 3 && s[0] == 1 && s[1] > 4 && s[2] > 0)?;
        let (_, ds) = &outputs[det];
        let protos = outputs.iter().position(|(_, s)| s.len() == 4 && s[0] == 1);
        match (outputs.len(), protos) {
            (1, None) => Some(ModelLayout::YoloDet {
                detections: det,
                shape: YoloShape {
                    num_classes: ds[1] - 4,
                    num_coeffs: 0,
                    num_anchors: ds[2],
                },
            }),
            (2, Some(p)) => {
                let ps = &outputs[p].1;
                (ds[1] > 4 + ps[1] && ps[1] > 0 && ps[2] > 0 && ps[3] > 0).then(|| ModelLayout::YoloSeg {
                    detections: det,
                    protos: p,
                    shape: YoloShape {
                        num_classes: ds[1] - 4 - ps[1],
                        num_coeffs: ps[1],
                        num_anchors: ds[2],
                    },
                    proto_height: ps[2],
                    proto_width: ps[3],
                })
            }
            _ => None,
        }
    };
    match choice {
        LayoutChoice::YoloSeg | LayoutChoice::YoloDet => match yolo() {
            Some(l)
                if l.kind()
                    == if choice == LayoutChoice::YoloSeg {
                        "yolo_seg"
                    } else {
                        "yolo_det"
                    } =>
            {
                Ok(l)
            }
            _ => Err(format!(
                "the outputs are not in the {choice:?} layout; {}",
                found()
            )),
        },
        LayoutChoice::Yolact => yolact_layout(outputs).map_err(|e| format!("{e}; {}", found())),
        LayoutChoice::Auto => {
            if let Some(l) = yolo() {
                return Ok(l);
            }
            if outputs.len() >= 4 {
                return yolact_layout(outputs).map_err(|e| format!("{e}; {}", found()));
            }
            Err(format!(
                "no known output layout (YOLOv8-seg: [1, 4+nc+nm, N] and [1, nm, h, w]; YOLOv8 \
                 detection: [1, 4+nc, N]; YOLACT: loc, conf, mask, proto, priors); {}",
                found()
            ))
        }
    }
}

fn yolact_layout(outputs: &[(String, Vec<usize>)]) -> Result<ModelLayout, String> {
    let by_name = |keys: &[&str]| {
        outputs
            .iter()
            .position(|(n, _)| keys.iter().any(|k| n.to_ascii_lowercase().contains(k)))
    };
    let squeeze = |s: &[usize]| -> Vec<usize> {
        let mut v = s.to_vec();
        while v.len() > 2 && v[0] == 1 {
            v.remove(0);
        }
        v
    };
    let proto = by_name(&["proto"]).ok_or("YOLACT: no output named proto")?;
    let priors = by_name(&["prior"]);
    let decoded = by_name(&["box"]);
    let loc = by_name(&["loc"])
        .or(decoded)
        .ok_or("YOLACT: no output named loc (or boxes)")?;
    let conf = by_name(&["conf", "score"]).ok_or("YOLACT: no output named conf")?;
    let coeffs = by_name(&["mask", "coef"]).ok_or("YOLACT: no output named mask (coefficients)")?;
    let loc_s = squeeze(&outputs[loc].1);
    let conf_s = squeeze(&outputs[conf].1);
    let coef_s = squeeze(&outputs[coeffs].1);
    let proto_s = &outputs[proto].1;
    if loc_s.len() != 2 || loc_s[1] != 4 {
        return Err(format!("YOLACT: {} is not [1, P, 4]", outputs[loc].0));
    }
    let p = loc_s[0];
    if conf_s.len() != 2 || conf_s[0] != p || conf_s[1] < 2 {
        return Err(format!("YOLACT: {} is not [1, {p}, C + 1]", outputs[conf].0));
    }
    if coef_s.len() != 2 || coef_s[0] != p || coef_s[1] == 0 {
        return Err(format!("YOLACT: {} is not [1, {p}, K]", outputs[coeffs].0));
    }
    let k = coef_s[1];
    let (proto_height, proto_width, proto_layout) = match proto_s[..] {
        [1, h, w, c] if c == k => (h, w, ProtoLayout::Hwc),
        [1, c, h, w] if c == k => (h, w, ProtoLayout::Chw),
        _ => {
            return Err(format!(
                "YOLACT: {} is not [1, H, W, {k}] or [1, {k}, H, W]",
                outputs[proto].0
            ));
        }
    };
    if let Some(pr) = priors {
        let s = squeeze(&outputs[pr].1);
        if s != [p, 4] {
            return Err(format!("YOLACT: {} is not [{p}, 4]", outputs[pr].0));
        }
    } else if decoded != Some(loc) {
        return Err("YOLACT: the model outputs neither priors nor decoded boxes".into());
    }
    Ok(ModelLayout::Yolact {
        loc,
        conf,
        coeffs,
        proto,
        priors,
        num_priors: p,
        num_conf: conf_s[1],
        num_coeffs: k,
        proto_height,
        proto_width,
        proto_layout,
    })
}

/// Post-processing parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PostParams {
    /// Score threshold.
    pub conf_threshold: f32,
    /// NMS IoU threshold.
    pub iou_threshold: f32,
    /// Detections per frame.
    pub max_detections: usize,
    /// Mask probability cut.
    pub mask_threshold: f32,
    /// YOLACT per-class candidates.
    pub top_k: usize,
    /// YOLACT variances.
    pub variances: [f32; 2],
}

/// A box's frame pixels as a mask (detection-only models).
pub fn box_mask(bbox_frame: [f32; 4], width: u32, height: u32) -> Mask {
    let (c0, c1, r0, r1) = pixel_range(bbox_frame, width, height);
    let roi = PixelRect {
        x: c0,
        y: r0,
        w: c1 - c0,
        h: r1 - r0,
    };
    Mask {
        frame_width: width,
        frame_height: height,
        roi: if roi.w == 0 || roi.h == 0 {
            PixelRect::default()
        } else {
            roi
        },
        bits: vec![true; roi.w as usize * roi.h as usize],
    }
}

fn check(view: &TensorView<'_>, name: &str) -> Result<(), String> {
    let n: usize = view.shape.iter().product();
    if n != view.data.len() {
        return Err(format!(
            "{name}: shape {:?} but {} values",
            view.shape,
            view.data.len()
        ));
    }
    Ok(())
}

/// Where a candidate's mask coefficients are.
enum Coeffs<'a> {
    None,
    /// Columns of YOLO's `output0`.
    Yolo(&'a [f32], YoloShape),
    /// Rows of `P × K` (YOLACT).
    Rows(&'a [f32], usize),
}

impl Coeffs<'_> {
    fn of(&self, anchor: usize) -> Vec<f32> {
        match self {
            Self::None => Vec::new(),
            Self::Yolo(data, shape) => yolo::coefficients(data, shape, anchor),
            Self::Rows(data, k) => data[anchor * k..(anchor + 1) * k].to_vec(),
        }
    }
}

/// Decodes one frame's outputs into detections in frame pixels, best first. Errors when the
/// tensors do not match the layout or the labels.
pub fn postprocess(
    layout: &ModelLayout,
    outputs: &[TensorView<'_>],
    t: &InputTransform,
    params: &PostParams,
    labels: &[String],
) -> Result<Vec<Detection>, String> {
    let get = |i: usize| -> Result<&TensorView<'_>, String> {
        let v = outputs
            .get(i)
            .ok_or_else(|| format!("output {i} missing ({} outputs)", outputs.len()))?;
        check(v, &format!("output {i}"))?;
        Ok(v)
    };
    if labels.len() != layout.num_classes() {
        return Err(format!(
            "{} labels for a model with {} classes",
            labels.len(),
            layout.num_classes()
        ));
    }
    let (cands, protos, coeff_of): (Vec<Candidate>, Option<Protos<'_>>, Coeffs<'_>) = match layout {
        ModelLayout::YoloDet { detections, shape } => {
            let d = get(*detections)?;
            let c = yolo::decode(
                d.data,
                shape,
                params.conf_threshold,
                params.iou_threshold,
                params.max_detections,
            )?;
            (c, None, Coeffs::None)
        }
        ModelLayout::YoloSeg {
            detections,
            protos,
            shape,
            proto_height,
            proto_width,
        } => {
            let d = get(*detections)?;
            let p = get(*protos)?;
            let c = yolo::decode(
                d.data,
                shape,
                params.conf_threshold,
                params.iou_threshold,
                params.max_detections,
            )?;
            let pr = Protos {
                data: p.data,
                channels: shape.num_coeffs,
                height: *proto_height,
                width: *proto_width,
                layout: ProtoLayout::Chw,
            };
            pr.check()?;
            (c, Some(pr), Coeffs::Yolo(d.data, *shape))
        }
        ModelLayout::Yolact {
            loc,
            conf,
            coeffs,
            proto,
            priors,
            num_priors,
            num_conf,
            num_coeffs,
            proto_height,
            proto_width,
            proto_layout,
        } => {
            let tensors = YolactTensors {
                loc: get(*loc)?.data,
                conf: get(*conf)?.data,
                priors: match priors {
                    Some(i) => Some(get(*i)?.data),
                    None => None,
                },
                num_priors: *num_priors,
                num_conf: *num_conf,
            };
            let yp = YolactParams {
                conf_threshold: params.conf_threshold,
                iou_threshold: params.iou_threshold,
                top_k: params.top_k,
                max_detections: params.max_detections,
                variances: params.variances,
            };
            let c = yolact::detect(&tensors, &yp, t.input_width, t.input_height)?;
            let cf = get(*coeffs)?.data;
            let k = *num_coeffs;
            if cf.len() != num_priors * k {
                return Err(format!(
                    "mask coefficients: {} values, expected {num_priors}x{k}",
                    cf.len()
                ));
            }
            let pr = Protos {
                data: get(*proto)?.data,
                channels: k,
                height: *proto_height,
                width: *proto_width,
                layout: *proto_layout,
            };
            pr.check()?;
            (c, Some(pr), Coeffs::Rows(cf, k))
        }
    };
    Ok(cands
        .into_iter()
        .map(|c| {
            let bbox = t.box_to_frame(c.bbox_input);
            let mask = match &protos {
                Some(p) => assemble_mask(p, &coeff_of.of(c.anchor), bbox, t, params.mask_threshold),
                None => box_mask(bbox, t.src_width, t.src_height),
            };
            Detection {
                class_id: c.class_id,
                class_name: labels[c.class_id as usize].clone(),
                score: c.score,
                bbox,
                mask,
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outs(list: &[(&str, &[usize])]) -> Vec<(String, Vec<usize>)> {
        list.iter().map(|(n, s)| (n.to_string(), s.to_vec())).collect()
    }

    #[test]
    fn recognises_yolo_seg_det_and_yolact_and_lists_unknown_outputs() {
        let seg = detect_layout(
            &outs(&[("output0", &[1, 116, 8400]), ("output1", &[1, 32, 160, 160])]),
            LayoutChoice::Auto,
        )
        .expect("seg");
        assert_eq!(seg.kind(), "yolo_seg");
        assert_eq!(seg.num_classes(), 80);
        let det = detect_layout(&outs(&[("output0", &[1, 6, 2100])]), LayoutChoice::Auto).expect("det");
        assert_eq!((det.kind(), det.num_classes()), ("yolo_det", 2));
        let ya = detect_layout(
            &outs(&[
                ("loc", &[1, 100, 4]),
                ("conf", &[1, 100, 3]),
                ("mask", &[1, 100, 8]),
                ("priors", &[100, 4]),
                ("proto", &[1, 20, 20, 8]),
            ]),
            LayoutChoice::Auto,
        )
        .expect("yolact");
        assert_eq!((ya.kind(), ya.num_classes()), ("yolact", 2));
        let err = detect_layout(
            &outs(&[("logits", &[1, 1000]), ("feat", &[1, 3])]),
            LayoutChoice::Auto,
        )
        .expect_err("unknown");
        assert!(
            err.contains("logits [1, 1000]") && err.contains("feat [1, 3]"),
            "{err}"
        );
        let err =
            detect_layout(&outs(&[("output0", &[1, 6, 2100])]), LayoutChoice::YoloSeg).expect_err("not seg");
        assert!(err.contains("output0 [1, 6, 2100]"), "{err}");
    }

    #[test]
    fn wrong_label_count_is_an_error() {
        let layout = detect_layout(&outs(&[("output0", &[1, 6, 1])]), LayoutChoice::Auto).expect("det");
        let data = [10.0, 10.0, 4.0, 4.0, 0.9, 0.1];
        let shape = [1usize, 6, 1];
        let view = TensorView {
            shape: &shape,
            data: &data,
        };
        let t = InputTransform::letterbox(20, 20, 20, 20);
        let params = PostParams {
            conf_threshold: 0.25,
            iou_threshold: 0.5,
            max_detections: 10,
            mask_threshold: 0.5,
            top_k: 10,
            variances: [0.1, 0.2],
        };
        let err = postprocess(&layout, &[view], &t, &params, &["a".to_string()]).expect_err("1 != 2");
        assert!(err.contains("1 labels") && err.contains("2 classes"), "{err}");
        let labels = ["a".to_string(), "b".to_string()];
        let d = postprocess(&layout, &[view], &t, &params, &labels).expect("fits");
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].bbox, [8.0, 8.0, 12.0, 12.0]);
        assert_eq!(d[0].mask.count(), 16);
        assert_eq!(d[0].class_name, "a");
    }
}
