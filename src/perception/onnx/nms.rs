//! Non-maximum suppression: greedy class-aware NMS (as torchvision's `batched_nms`, which
//! ultralytics uses) and YOLACT's Fast NMS.
//!
//! Boxes are `[x0, y0, x1, y1]` with `x1 >= x0`, `y1 >= y0`; IoU uses the plain areas
//! `(x1 - x0) * (y1 - y0)` (no `+ 1`). Boxes with zero area have IoU 0 with everything.

/// Intersection over union of two boxes; 0 when the union is empty.
pub fn iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area_a = (a[2] - a[0]).max(0.0) * (a[3] - a[1]).max(0.0);
    let area_b = (b[2] - b[0]).max(0.0) * (b[3] - b[1]).max(0.0);
    let union = area_a + area_b - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// Indices of `scores` sorted by descending score; ties keep index order. NaN scores go last.
pub fn order_by_score(scores: &[f32]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&i, &j| {
        let (a, b) = (scores[i], scores[j]);
        a.is_nan()
            .cmp(&b.is_nan())
            .then_with(|| b.total_cmp(&a))
            .then(i.cmp(&j))
    });
    order
}

/// Greedy class-aware NMS. Visits candidates from the best score down and keeps one unless
/// its IoU with an already kept box *of the same class* exceeds `iou_threshold`. Returns the
/// kept indices, best first, at most `max_keep`.
pub fn nms_class_aware(
    boxes: &[[f32; 4]],
    scores: &[f32],
    classes: &[u32],
    iou_threshold: f32,
    max_keep: usize,
) -> Vec<usize> {
    let mut kept: Vec<usize> = Vec::new();
    for i in order_by_score(scores) {
        if kept.len() >= max_keep {
            break;
        }
        let suppressed = kept
            .iter()
            .any(|&k| classes[k] == classes[i] && iou(&boxes[k], &boxes[i]) > iou_threshold);
        if !suppressed {
            kept.push(i);
        }
    }
    kept
}

/// YOLACT's Fast NMS over one class. `order` lists candidate indices by descending score
/// (already cut to `top_k`). Candidate `order[j]` is kept when its IoU with every *better*
/// candidate `order[i]`, `i < j`, is at most `iou_threshold`, whether or not that better one
/// was itself kept: the upper-triangular IoU matrix's column maximum, as in the paper. This
/// suppresses more than greedy NMS does, never less. Returns the kept indices in `order`'s order.
pub fn fast_nms(boxes: &[[f32; 4]], order: &[usize], iou_threshold: f32) -> Vec<usize> {
    let mut kept = Vec::new();
    for (j, &bj) in order.iter().enumerate() {
        let max_iou = order[..j]
            .iter()
            .map(|&bi| iou(&boxes[bi], &boxes[bj]))
            .fold(0.0f32, f32::max);
        if max_iou <= iou_threshold {
            kept.push(bj);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_boxes(rng: &mut ChaCha8Rng, n: usize) -> (Vec<[f32; 4]>, Vec<f32>, Vec<u32>) {
        let mut boxes = Vec::new();
        for _ in 0..n {
            let (x, y) = (rng.random_range(0.0..100.0f32), rng.random_range(0.0..100.0f32));
            let (w, h) = (rng.random_range(5.0..40.0f32), rng.random_range(5.0..40.0f32));
            boxes.push([x, y, x + w, y + h]);
        }
        // Scores on a coarse grid so that ties occur and their order is exercised.
        let scores = (0..n).map(|_| rng.random_range(0..20) as f32 / 20.0).collect();
        let classes = (0..n).map(|_| rng.random_range(0..3)).collect();
        (boxes, scores, classes)
    }

    #[test]
    fn iou_of_known_boxes() {
        assert_eq!(iou(&[0.0, 0.0, 2.0, 2.0], &[1.0, 0.0, 3.0, 2.0]), 2.0 / 6.0);
        assert_eq!(iou(&[0.0, 0.0, 1.0, 1.0], &[2.0, 2.0, 3.0, 3.0]), 0.0);
        assert_eq!(iou(&[0.0, 0.0, 0.0, 0.0], &[0.0, 0.0, 0.0, 0.0]), 0.0);
        assert_eq!(iou(&[1.0, 1.0, 4.0, 5.0], &[1.0, 1.0, 4.0, 5.0]), 1.0);
    }

    /// Brute force of the definition: a candidate survives greedy NMS iff no *surviving*
    /// candidate of its class ranked above it overlaps it beyond the threshold. Checked by
    /// recomputing survival rank by rank over all pairs.
    #[test]
    fn class_aware_nms_matches_brute_force_on_random_boxes() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for round in 0..200 {
            let n = rng.random_range(0..60);
            let (boxes, scores, classes) = random_boxes(&mut rng, n);
            let thr = [0.3f32, 0.5, 0.7][round % 3];
            let got = nms_class_aware(&boxes, &scores, &classes, thr, usize::MAX);
            // Rank: strictly better score, or equal score and lower index.
            let better = |i: usize, j: usize| scores[i] > scores[j] || (scores[i] == scores[j] && i < j);
            let mut alive = vec![false; n];
            let mut ranked: Vec<usize> = (0..n).collect();
            ranked.sort_by(|&a, &b| {
                (0..n)
                    .filter(|&k| better(k, a))
                    .count()
                    .cmp(&(0..n).filter(|&k| better(k, b)).count())
            });
            for &j in &ranked {
                alive[j] = !(0..n).any(|i| {
                    alive[i] && better(i, j) && classes[i] == classes[j] && iou(&boxes[i], &boxes[j]) > thr
                });
            }
            let expected: Vec<usize> = ranked.iter().copied().filter(|&j| alive[j]).collect();
            assert_eq!(got, expected, "round {round}");
            // No two kept boxes of one class overlap beyond the threshold.
            for (a, &i) in got.iter().enumerate() {
                for &j in &got[a + 1..] {
                    assert!(classes[i] != classes[j] || iou(&boxes[i], &boxes[j]) <= thr);
                }
            }
        }
    }

    #[test]
    fn nan_scores_sort_last_and_ties_keep_index_order() {
        let order = order_by_score(&[0.5, f32::NAN, 0.9, 0.5, -f32::NAN, 0.1]);
        assert_eq!(&order[..4], [2, 0, 3, 5]);
        assert!(order[4..].contains(&1) && order[4..].contains(&4));
    }

    #[test]
    fn max_keep_cuts_the_best_first_list() {
        let boxes = [[0.0, 0.0, 1.0, 1.0], [5.0, 5.0, 6.0, 6.0], [9.0, 9.0, 10.0, 10.0]];
        let got = nms_class_aware(&boxes, &[0.2, 0.9, 0.5], &[0, 0, 0], 0.5, 2);
        assert_eq!(got, [1, 2]);
    }

    #[test]
    fn fast_nms_matches_its_matrix_definition_and_is_a_subset_of_greedy() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..200 {
            let n = rng.random_range(0..50);
            let (boxes, scores, _) = random_boxes(&mut rng, n);
            let order = order_by_score(&scores);
            let got = fast_nms(&boxes, &order, 0.5);
            // Matrix definition: X = triu(IoU, 1); keep column j when max_i X[i, j] <= t.
            let mut expected = Vec::new();
            for j in 0..n {
                let col_max = (0..j)
                    .map(|i| iou(&boxes[order[i]], &boxes[order[j]]))
                    .fold(0.0f32, f32::max);
                if col_max <= 0.5 {
                    expected.push(order[j]);
                }
            }
            assert_eq!(got, expected);
            let greedy = nms_class_aware(&boxes, &scores, &vec![0; n], 0.5, usize::MAX);
            assert!(got.iter().all(|k| greedy.contains(k)));
        }
    }

    #[test]
    fn fast_nms_suppresses_by_a_suppressed_box_where_greedy_does_not() {
        // A > B > C in score; A overlaps B, B overlaps C, A does not overlap C.
        let boxes = [
            [0.0, 0.0, 10.0, 10.0],
            [3.0, 0.0, 13.0, 10.0],
            [6.0, 0.0, 16.0, 10.0],
        ];
        let order = [0, 1, 2];
        assert_eq!(fast_nms(&boxes, &order, 0.3), [0]);
        assert_eq!(
            nms_class_aware(&boxes, &[0.9, 0.8, 0.7], &[0, 0, 0], 0.3, 10),
            [0, 2]
        );
    }
}
