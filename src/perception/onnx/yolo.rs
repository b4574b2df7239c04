//! Decoding YOLOv8 / YOLO11 outputs as ultralytics exports them.
//!
//! `output0` is `[1, 4 + nc + nm, N]`, channel-major: rows 0-3 the box centre x, centre y,
//! width and height in input pixels, rows `4..4 + nc` the class scores (already sigmoid, no
//! separate objectness), rows `4 + nc..` the `nm` mask coefficients (`nm = 0` for
//! detection-only models, 32 for `-seg`). `output1` (seg only) is `[1, nm, H/4, W/4]`.

use super::nms::nms_class_aware;

/// A decoded candidate before masks: box in input pixels, best class and its score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// `[x0, y0, x1, y1]` in model-input pixels.
    pub bbox_input: [f32; 4],
    /// Best class score.
    pub score: f32,
    /// Best class index.
    pub class_id: u32,
    /// Which anchor / prior (column of `output0`, row of YOLACT's tensors) it came from, to
    /// fetch its mask coefficients.
    pub anchor: usize,
}

/// The shape of a YOLO `output0`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct YoloShape {
    /// Number of classes.
    pub num_classes: usize,
    /// Mask coefficients per anchor (0 for detection-only).
    pub num_coeffs: usize,
    /// Anchors (columns).
    pub num_anchors: usize,
}

impl YoloShape {
    /// Rows of `output0`: `4 + nc + nm`.
    pub fn rows(&self) -> usize {
        4 + self.num_classes + self.num_coeffs
    }
}

/// All anchors whose best class score exceeds `conf_threshold`, in anchor order. The best
/// class is the first one with the highest score. NaN scores never pass; anchors with a
/// non-finite box are dropped.
///
/// Errors when `output0` does not hold `shape.rows() * shape.num_anchors` values.
pub fn candidates(output0: &[f32], shape: &YoloShape, conf_threshold: f32) -> Result<Vec<Candidate>, String> {
    let n = shape.num_anchors;
    if output0.len() != shape.rows() * n {
        return Err(format!(
            "output0 has {} values, expected [1, {}, {n}]",
            output0.len(),
            shape.rows()
        ));
    }
    if shape.num_classes == 0 {
        return Err("output0 has no class rows".into());
    }
    // Channel-major: a pass per class row over contiguous memory keeps the best score per
    // anchor (a branch-free max the compiler vectorises); the class is found afterwards, only
    // for the anchors above the threshold.
    let mut best = vec![f32::NEG_INFINITY; n];
    for c in 0..shape.num_classes {
        let row = &output0[(4 + c) * n..(5 + c) * n];
        for (b, &s) in best.iter_mut().zip(row) {
            *b = if s > *b { s } else { *b };
        }
    }
    let mut out = Vec::new();
    for (i, &score) in best.iter().enumerate() {
        if score > conf_threshold {
            let class_id = (0..shape.num_classes)
                .position(|c| output0[(4 + c) * n + i] == score)
                .unwrap_or(0) as u32;
            let (cx, cy, w, h) = (output0[i], output0[n + i], output0[2 * n + i], output0[3 * n + i]);
            if ![cx, cy, w, h].iter().all(|v| v.is_finite()) {
                continue;
            }
            out.push(Candidate {
                bbox_input: [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0],
                score,
                class_id,
                anchor: i,
            });
        }
    }
    Ok(out)
}

/// The mask coefficients of one anchor (column) of `output0`.
pub fn coefficients(output0: &[f32], shape: &YoloShape, anchor: usize) -> Vec<f32> {
    let n = shape.num_anchors;
    let first = 4 + shape.num_classes;
    (0..shape.num_coeffs)
        .map(|k| output0[(first + k) * n + anchor])
        .collect()
}

/// Candidates above the threshold, class-aware NMS, best first, at most `max_detections`.
pub fn decode(
    output0: &[f32],
    shape: &YoloShape,
    conf_threshold: f32,
    iou_threshold: f32,
    max_detections: usize,
) -> Result<Vec<Candidate>, String> {
    let cands = candidates(output0, shape, conf_threshold)?;
    let boxes: Vec<[f32; 4]> = cands.iter().map(|c| c.bbox_input).collect();
    let scores: Vec<f32> = cands.iter().map(|c| c.score).collect();
    let classes: Vec<u32> = cands.iter().map(|c| c.class_id).collect();
    Ok(
        nms_class_aware(&boxes, &scores, &classes, iou_threshold, max_detections)
            .into_iter()
            .map(|i| cands[i])
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Builds `output0` from per-anchor (cx, cy, w, h, scores, coeffs).
    fn tensor(anchors: &[([f32; 4], Vec<f32>, Vec<f32>)]) -> (Vec<f32>, YoloShape) {
        let shape = YoloShape {
            num_classes: anchors[0].1.len(),
            num_coeffs: anchors[0].2.len(),
            num_anchors: anchors.len(),
        };
        let n = anchors.len();
        let mut t = vec![0f32; shape.rows() * n];
        for (i, (b, s, m)) in anchors.iter().enumerate() {
            for (r, v) in b.iter().chain(s).chain(m).enumerate() {
                t[r * n + i] = *v;
            }
        }
        (t, shape)
    }

    #[test]
    fn decodes_exact_boxes_classes_scores_and_coefficients() {
        let (t, shape) = tensor(&[
            ([100.0, 50.0, 20.0, 10.0], vec![0.1, 0.9, 0.3], vec![1.0, -1.0]),
            ([10.0, 10.0, 4.0, 4.0], vec![0.2, 0.1, 0.24], vec![2.0, 3.0]),
            ([101.0, 51.0, 20.0, 10.0], vec![0.1, 0.8, 0.3], vec![0.5, 0.5]),
            ([300.0, 200.0, 40.0, 60.0], vec![0.7, 0.7, 0.1], vec![4.0, 5.0]),
        ]);
        let c = candidates(&t, &shape, 0.25).expect("shape fits");
        assert_eq!(c.len(), 3);
        assert_eq!(c[0].bbox_input, [90.0, 45.0, 110.0, 55.0]);
        assert_eq!((c[0].class_id, c[0].score, c[0].anchor), (1, 0.9, 0));
        // A tie picks the first class.
        assert_eq!((c[2].class_id, c[2].score, c[2].anchor), (0, 0.7, 3));
        assert_eq!(coefficients(&t, &shape, 3), [4.0, 5.0]);
        let d = decode(&t, &shape, 0.25, 0.5, 10).expect("shape fits");
        // Anchor 2 overlaps anchor 0 (same class) and goes; anchor 3 stays.
        assert_eq!(d.iter().map(|c| c.anchor).collect::<Vec<_>>(), [0, 3]);
        assert_eq!(decode(&t, &shape, 0.25, 0.5, 1).expect("fits").len(), 1);
    }

    #[test]
    fn nan_scores_and_non_finite_boxes_are_dropped() {
        let (t, shape) = tensor(&[
            ([10.0, 10.0, 2.0, 2.0], vec![f32::NAN, 0.9], vec![]),
            ([f32::NAN, 10.0, 2.0, 2.0], vec![0.9, 0.1], vec![]),
            ([10.0, 10.0, f32::INFINITY, 2.0], vec![0.9, 0.1], vec![]),
            ([20.0, 20.0, 2.0, 2.0], vec![f32::NAN, f32::NAN], vec![]),
        ]);
        let c = candidates(&t, &shape, 0.5).expect("fits");
        assert_eq!(
            c.iter().map(|c| (c.anchor, c.class_id)).collect::<Vec<_>>(),
            [(0, 1)]
        );
    }

    #[test]
    fn wrong_length_is_an_error() {
        let shape = YoloShape {
            num_classes: 2,
            num_coeffs: 0,
            num_anchors: 5,
        };
        let err = candidates(&[0.0; 29], &shape, 0.5).expect_err("29 != 30");
        assert!(err.contains("[1, 6, 5]"), "{err}");
    }
}
