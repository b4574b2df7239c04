//! Decoding YOLACT / YOLACT-Edge outputs as they are exported to ONNX.
//!
//! Supported: the model outputs `loc` `[1, P, 4]` (offsets against the priors), `conf`
//! `[1, P, C + 1]` (softmax scores, column 0 the background), `mask` `[1, P, K]` (mask
//! coefficients, already tanh), `proto` `[1, H, W, K]` (or `[1, K, H, W]`) and `priors`
//! `[P, 4]` (or `[1, P, 4]`; centre x, centre y, width, height relative to the input). The
//! priors are decoded by us with YOLACT's variances: centre `prior_c + loc_c * v0 * prior_wh`,
//! size `prior_wh * exp(loc_wh * v1)`. A model that outputs decoded boxes instead (a `boxes`
//! output `[1, P, 4]` with relative `x0, y0, x1, y1`) is supported too. Models that output
//! neither priors nor decoded boxes are not (their priors depend on the training config).
//!
//! Selection follows YOLACT's `Detect`: priors whose best foreground score exceeds the
//! confidence threshold, per class the `top_k` best, [Fast NMS](super::nms::fast_nms) per class,
//! then the score threshold again on each surviving (prior, class) pair, best first, cut to the
//! detection limit.

use super::nms::{fast_nms, order_by_score};
use super::yolo::Candidate;

/// Borrowed YOLACT outputs (batch axis dropped).
#[derive(Debug, Clone, Copy)]
pub struct YolactTensors<'a> {
    /// Box offsets against the priors, `P × 4`; or decoded relative boxes when `priors` is `None`.
    pub loc: &'a [f32],
    /// Scores, `P × (C + 1)`, column 0 background.
    pub conf: &'a [f32],
    /// Priors `P × 4` (cx, cy, w, h relative), or `None` when `loc` holds decoded boxes.
    pub priors: Option<&'a [f32]>,
    /// Number of priors `P`.
    pub num_priors: usize,
    /// Columns of `conf`, `C + 1`.
    pub num_conf: usize,
}

/// Selection parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YolactParams {
    /// Score threshold (0..1).
    pub conf_threshold: f32,
    /// Fast NMS IoU threshold.
    pub iou_threshold: f32,
    /// Candidates per class entering Fast NMS.
    pub top_k: usize,
    /// Detections kept per frame.
    pub max_detections: usize,
    /// `[centre, size]` variances.
    pub variances: [f32; 2],
}

/// Relative `[x0, y0, x1, y1]` boxes of all priors.
pub fn decode_boxes(t: &YolactTensors<'_>, variances: [f32; 2]) -> Result<Vec<[f32; 4]>, String> {
    let p = t.num_priors;
    if t.loc.len() != p * 4 {
        return Err(format!("loc has {} values, expected [1, {p}, 4]", t.loc.len()));
    }
    let Some(priors) = t.priors else {
        return Ok(t.loc.chunks_exact(4).map(|b| [b[0], b[1], b[2], b[3]]).collect());
    };
    if priors.len() != p * 4 {
        return Err(format!("priors have {} values, expected [{p}, 4]", priors.len()));
    }
    Ok(t.loc
        .chunks_exact(4)
        .zip(priors.chunks_exact(4))
        .map(|(l, pr)| {
            let cx = pr[0] + l[0] * variances[0] * pr[2];
            let cy = pr[1] + l[1] * variances[0] * pr[3];
            let w = pr[2] * (l[2] * variances[1]).exp();
            let h = pr[3] * (l[3] * variances[1]).exp();
            [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0]
        })
        .collect())
}

/// Detections as candidates with boxes in input pixels (`input_width × input_height`) and
/// class ids counted from 0 without the background.
pub fn detect(
    t: &YolactTensors<'_>,
    params: &YolactParams,
    input_width: u32,
    input_height: u32,
) -> Result<Vec<Candidate>, String> {
    let (p, nc1) = (t.num_priors, t.num_conf);
    if nc1 < 2 {
        return Err(format!(
            "conf has {nc1} columns: needs background plus at least one class"
        ));
    }
    if t.conf.len() != p * nc1 {
        return Err(format!(
            "conf has {} values, expected [1, {p}, {nc1}]",
            t.conf.len()
        ));
    }
    let boxes = decode_boxes(t, params.variances)?;
    let rows: Vec<&[f32]> = t.conf.chunks_exact(nc1).collect();
    let live: Vec<usize> = (0..p)
        .filter(|&i| rows[i][1..].iter().copied().fold(f32::NEG_INFINITY, f32::max) > params.conf_threshold)
        .collect();
    let mut found: Vec<Candidate> = Vec::new();
    for class in 0..nc1 - 1 {
        let scores: Vec<f32> = live.iter().map(|&i| rows[i][class + 1]).collect();
        let mut order = order_by_score(&scores);
        order.truncate(params.top_k);
        let order: Vec<usize> = order.into_iter().map(|k| live[k]).collect();
        for i in fast_nms(&boxes, &order, params.iou_threshold) {
            let score = rows[i][class + 1];
            let b = boxes[i];
            if score > params.conf_threshold && b.iter().all(|v| v.is_finite()) {
                found.push(Candidate {
                    bbox_input: [
                        b[0] * input_width as f32,
                        b[1] * input_height as f32,
                        b[2] * input_width as f32,
                        b[3] * input_height as f32,
                    ],
                    score,
                    class_id: class as u32,
                    anchor: i,
                });
            }
        }
    }
    let scores: Vec<f32> = found.iter().map(|c| c.score).collect();
    let mut order = order_by_score(&scores);
    order.truncate(params.max_detections);
    Ok(order.into_iter().map(|i| found[i]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    const PARAMS: YolactParams = YolactParams {
        conf_threshold: 0.3,
        iou_threshold: 0.5,
        top_k: 200,
        max_detections: 100,
        variances: [0.1, 0.2],
    };

    #[test]
    fn prior_decoding_matches_the_formula() {
        let loc = [1.0, -2.0, 0.5, 0.0];
        let priors = [0.5, 0.5, 0.2, 0.4];
        let t = YolactTensors {
            loc: &loc,
            conf: &[],
            priors: Some(&priors),
            num_priors: 1,
            num_conf: 0,
        };
        let b = decode_boxes(&t, [0.1, 0.2]).expect("fits")[0];
        let (cx, cy) = (0.5 + 0.1 * 0.2, 0.5 - 2.0 * 0.1 * 0.4);
        let (w, h) = (0.2 * (0.1f32).exp(), 0.4);
        let expected = [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0];
        for (g, e) in b.iter().zip(expected) {
            assert!((g - e).abs() < 1e-6, "{b:?} vs {expected:?}");
        }
    }

    #[test]
    fn detect_selects_per_class_with_fast_nms_and_background_ignored() {
        // Four priors, decoded boxes given directly (relative), 2 classes + background.
        let loc = [
            0.125, 0.125, 0.375, 0.375, // 0
            0.1328125, 0.125, 0.3828125, 0.375, // 1: overlaps 0
            0.625, 0.625, 0.875, 0.875, // 2
            0.0, 0.0, 1.0, 1.0, // 3: background
        ];
        let conf = [
            0.1, 0.8, 0.1, //
            0.2, 0.7, 0.1, //
            0.1, 0.35, 0.55, //
            0.9, 0.05, 0.05, //
        ];
        let t = YolactTensors {
            loc: &loc,
            conf: &conf,
            priors: None,
            num_priors: 4,
            num_conf: 3,
        };
        let d = detect(&t, &PARAMS, 128, 256).expect("fits");
        // Prior 1 is suppressed by prior 0 in class 0; prior 2 is kept in both classes (each
        // score above 0.3), class 1 first; prior 3 is background.
        let got: Vec<(usize, u32, f32)> = d.iter().map(|c| (c.anchor, c.class_id, c.score)).collect();
        assert_eq!(got, [(0, 0, 0.8), (2, 1, 0.55), (2, 0, 0.35)]);
        assert_eq!(d[0].bbox_input, [16.0, 32.0, 48.0, 96.0]);
        let mut one = PARAMS;
        one.max_detections = 1;
        assert_eq!(detect(&t, &one, 100, 200).expect("fits").len(), 1);
        let bad = YolactTensors { num_priors: 5, ..t };
        assert!(detect(&bad, &PARAMS, 100, 200).is_err());
    }
}
