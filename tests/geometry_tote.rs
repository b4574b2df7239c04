//! Seed-1 localization on the shared tote scene (ARC2017 tote: 8 instance masks, far outliers).
//!
//! The seed's fixed ε = 3.5 mm, μ = 30 removes most of every mask's points at this range and
//! drops an object entirely; the range-adaptive ε keeps every instance. These tests print the
//! removal rates of both (run with `--nocapture`) and assert the difference.

mod geometry_support;

use pickcell::geometry::{
    DbscanParams, Eps, InstanceLocalization, LocalizeParams, OrganizedCloud, dbscan_brute_force,
    dbscan_organized, localize_instances,
};

fn run(cloud: &OrganizedCloud, masks: &[pickcell::perception::Mask], eps: Eps) -> Vec<InstanceLocalization> {
    let refs: Vec<_> = masks.iter().collect();
    let params = LocalizeParams {
        dbscan: DbscanParams { eps, min_points: 30 },
        ..LocalizeParams::default()
    };
    localize_instances(cloud, &refs, &params)
        .into_iter()
        .map(|r| r.expect("tote masks fit the frame"))
        .collect()
}

fn aggregate_removal(out: &[InstanceLocalization]) -> f32 {
    let removed: usize = out.iter().map(|r| r.removed).sum();
    let total: usize = out.iter().map(|r| r.points_in_mask).sum();
    removed as f32 / total as f32
}

fn report(name: &str, out: &[InstanceLocalization]) {
    eprintln!("{name}: aggregate removal rate {:.3}", aggregate_removal(out));
    for (k, r) in out.iter().enumerate() {
        eprintln!(
            "  instance {}: {} points, kept {}, removed {} ({:.1} %), {} clusters, box {:?}",
            k + 1,
            r.points_in_mask,
            r.kept,
            r.removed,
            100.0 * r.removal_rate,
            r.clusters,
            r.obb.map(|b| b.extents)
        );
    }
}

#[test]
fn adaptive_eps_keeps_every_tote_instance_where_the_seed_eps_drops_one() {
    let Some((scene, masks)) = geometry_support::load_tote().expect("tote loads") else {
        return;
    };
    assert_eq!(masks.len(), 8);
    let cloud = OrganizedCloud::from_depth(&scene.depth, &scene.intrinsics).expect("cloud");
    let fixed = run(&cloud, &masks, DbscanParams::SEED.eps);
    let adaptive_eps = Eps::adaptive_pixels(0.0035, 5.0, &scene.intrinsics);
    let adaptive = run(&cloud, &masks, adaptive_eps);
    report("fixed eps 3.5 mm, mu 30", &fixed);
    report("adaptive eps max(3.5 mm, 5 z / f), mu 30", &adaptive);

    // The seed's parameters: most points go, and at least one object is lost.
    assert!(fixed.iter().all(|r| r.removal_rate > 0.5));
    assert!(fixed.iter().any(|r| r.kept == 0 && r.obb.is_none()));
    assert!(aggregate_removal(&fixed) > 0.7);

    // Adaptive: every instance keeps a box and at least 40 % of its points, never fewer than
    // with the fixed ε, and the frame as a whole loses about a third.
    for (k, (a, f)) in adaptive.iter().zip(&fixed).enumerate() {
        assert!(
            a.obb.is_some() && a.kept * 10 >= a.points_in_mask * 4,
            "instance {}",
            k + 1
        );
        assert!(a.removal_rate <= f.removal_rate, "instance {}", k + 1);
        assert_eq!(a.kept + a.removed, a.points_in_mask);
        assert_eq!(a.kept, a.kept_pixels.len());
    }
    assert!(adaptive.iter().filter(|r| r.removal_rate < 0.1).count() >= 3);
    assert!(aggregate_removal(&adaptive) < 0.36);

    // What the adaptive ε still removes is not noise near the surface but parts of the mask
    // more than 15 mm away from the kept part: a fixed 15 mm ε removes nearly as much.
    let wide = run(&cloud, &masks, Eps::Fixed { eps_m: 0.015 });
    report("fixed eps 15 mm, mu 30", &wide);
    assert!(aggregate_removal(&adaptive) - aggregate_removal(&wide) < 0.06);
}

#[test]
fn kept_boxes_hold_their_points_and_lie_in_the_tote() {
    let Some((scene, masks)) = geometry_support::load_tote().expect("tote loads") else {
        return;
    };
    let cloud = OrganizedCloud::from_depth(&scene.depth, &scene.intrinsics).expect("cloud");
    let out = run(
        &cloud,
        &masks,
        Eps::adaptive_pixels(0.0035, 5.0, &scene.intrinsics),
    );
    for (k, r) in out.iter().enumerate() {
        let b = r.obb.expect("a box");
        for &i in &r.kept_pixels {
            assert!(
                b.contains(&cloud.points()[i as usize], 1e-5),
                "instance {}",
                k + 1
            );
        }
        // Objects in a tote seen from 0.45-0.65 m: boxes between 1 cm and 35 cm, centred there.
        assert!(
            b.extents.x < 0.35 && b.extents.x > 0.01,
            "instance {}: {:?}",
            k + 1,
            b.extents
        );
        assert!(
            b.center.z > 0.4 && b.center.z < 0.7,
            "instance {}: {:?}",
            k + 1,
            b.center
        );
    }
}

#[test]
fn organized_dbscan_equals_brute_force_on_the_tote_masks() {
    let Some((scene, masks)) = geometry_support::load_tote().expect("tote loads") else {
        return;
    };
    let cloud = OrganizedCloud::from_depth(&scene.depth, &scene.intrinsics).expect("cloud");
    let w = cloud.width();
    for (k, mask) in masks.iter().enumerate() {
        let sel = cloud.select_mask(mask).expect("selection");
        // Brute force is O(n²): keep a 40-row band of the big masks (≤ 2500 points).
        let mut sel = sel;
        if sel.len() > 2500 {
            let first_row = sel.indices[sel.len() / 2] / w;
            sel.indices
                .retain(|&i| (first_row..first_row + 40).contains(&(i / w)));
            sel.indices.truncate(2500);
        }
        for eps in [
            DbscanParams::SEED.eps,
            Eps::adaptive_pixels(0.0035, 5.0, &scene.intrinsics),
        ] {
            let params = DbscanParams { eps, min_points: 30 };
            let fast = dbscan_organized(&cloud, &sel, &params).expect("dbscan");
            let slow = dbscan_brute_force(&sel.points(&cloud), &params).expect("dbscan");
            assert_eq!(fast, slow, "instance {} with {eps:?}", k + 1);
        }
    }
}
