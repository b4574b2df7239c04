//! The simulator's geometry against brute force: analytic ray–shape entry points against
//! ray marching with the shapes' inside tests, and generated scenes (objects on the ground,
//! in view, not interpenetrating).

use nalgebra::{Point3, Vector3};
use pickcell_camera::sim::scene::{random_convex_polygon, random_object};
use pickcell_camera::sim::{LitterClass, SceneObject, Shape, SimConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The shapes under test with their sizes: every variant, round ones elliptic too.
fn shapes(rng: &mut ChaCha8Rng) -> Vec<(Shape, Vector3<f64>)> {
    let mut out = vec![
        (Shape::Box, Vector3::new(0.14, 0.09, 0.06)),
        (Shape::Cylinder, Vector3::new(0.066, 0.066, 0.122)),
        (Shape::Cylinder, Vector3::new(0.09, 0.02, 0.11)),
        (
            Shape::Bottle {
                neck_ratio: 0.4,
                shoulder_fraction: 0.2,
                neck_fraction: 0.12,
            },
            Vector3::new(0.065, 0.065, 0.23),
        ),
    ];
    for sides in [3, 6, 9] {
        let polygon = random_convex_polygon(rng, sides);
        out.push((Shape::Prism { polygon }, Vector3::new(0.09, 0.07, 0.035)));
    }
    out
}

/// First `t` in `(0, t_max]` where the ray is inside, found by marching with `step` and then
/// bisecting to 1e-12 m; `None` when no sample is inside.
fn march(
    shape: &Shape,
    size: &Vector3<f64>,
    o: &Point3<f64>,
    d: &Vector3<f64>,
    t_max: f64,
    step: f64,
) -> Option<f64> {
    let inside = |t: f64| shape.contains(size, &(o + d * t));
    let steps = (t_max / step).ceil() as usize;
    let first = (1..=steps).find(|&i| inside(i as f64 * step))?;
    let (mut lo, mut hi) = ((first - 1) as f64 * step, first as f64 * step);
    while hi - lo > 1e-12 {
        let mid = 0.5 * (lo + hi);
        if inside(mid) { hi = mid } else { lo = mid }
    }
    Some(hi)
}

#[test]
fn ray_entries_match_ray_marching_for_every_shape() {
    // Tolerance: the entry parameter agrees with bisection to 1e-9 m (unit rays). Marching
    // steps of 0.5 mm can step over a chord shorter than that near a silhouette, so a hit that
    // marching misses must be such a graze: its chord, measured by marching finely from the
    // hit, is below 0.5 mm.
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (shape, size) in shapes(&mut rng) {
        shape.validate(&size).expect("test shapes are valid");
        let (mut hits, mut misses) = (0, 0);
        for _ in 0..600 {
            let dir_out = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            if dir_out.norm() < 1e-3 {
                continue;
            }
            let origin = Point3::from(dir_out.normalize() * 0.4);
            let target = Point3::new(
                rng.random_range(-0.65..0.65) * size.x,
                rng.random_range(-0.65..0.65) * size.y,
                rng.random_range(-0.65..0.65) * size.z,
            );
            let d = (target - origin).normalize();
            let analytic = shape.intersect(&size, &origin, &d);
            let marched = march(&shape, &size, &origin, &d, 0.8, 5e-4);
            match (analytic, marched) {
                (Some(hit), Some(t)) => {
                    hits += 1;
                    assert!(
                        (hit.t - t).abs() < 1e-9,
                        "{shape:?}: analytic {} vs marched {t}",
                        hit.t
                    );
                    assert!((hit.normal.norm() - 1.0).abs() < 1e-12);
                    assert!(
                        hit.normal.dot(&d) < 0.0,
                        "{shape:?}: normal faces away from the ray"
                    );
                }
                (None, None) => misses += 1,
                (None, Some(t)) => {
                    panic!("{shape:?}: marching enters at {t}, analytic misses ({origin:?}, {d:?})")
                }
                (Some(hit), None) => {
                    let chord = (0..1000)
                        .filter(|i| shape.contains(&size, &(origin + d * (hit.t + *i as f64 * 1e-6))))
                        .count() as f64
                        * 1e-6;
                    assert!(
                        chord < 5e-4 && chord > 0.0,
                        "{shape:?}: analytic hit at {} but chord {chord}",
                        hit.t
                    );
                }
            }
        }
        assert!(
            hits > 120 && misses > 20,
            "{shape:?}: rays should both hit and miss ({hits}, {misses})"
        );
    }
}

#[test]
fn normals_point_out_of_the_solid() {
    // Just outside along the normal is outside, just inside is inside, for all but hits within
    // 1e-6 m of an edge (at most 1 % of them).
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    for (shape, size) in shapes(&mut rng) {
        let (mut checked, mut bad) = (0, 0);
        for _ in 0..1000 {
            let origin = Point3::from(
                Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
                .normalize()
                    * 0.4,
            );
            let target = Point3::new(
                rng.random_range(-0.4..0.4) * size.x,
                rng.random_range(-0.4..0.4) * size.y,
                rng.random_range(-0.4..0.4) * size.z,
            );
            let d = (target - origin).normalize();
            let Some(hit) = shape.intersect(&size, &origin, &d) else {
                continue;
            };
            let p = origin + d * hit.t;
            checked += 1;
            if shape.contains(&size, &(p + hit.normal * 1e-6))
                || !shape.contains(&size, &(p - hit.normal * 1e-6))
            {
                bad += 1;
            }
        }
        assert!(checked > 500, "{shape:?}: {checked}");
        assert!(
            bad * 100 <= checked,
            "{shape:?}: {bad} of {checked} normals wrong"
        );
    }
}

#[test]
fn ray_from_inside_a_piece_does_not_report_that_piece() {
    let size = Vector3::new(0.1, 0.1, 0.1);
    let hit = Shape::Box.intersect(&size, &Point3::origin(), &Vector3::new(0.0, 0.0, 1.0));
    assert!(hit.is_none());
}

#[test]
fn random_objects_stay_in_their_class_size_ranges() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..200 {
        for class in LitterClass::ALL {
            let (shape, size, _) = random_object(&mut rng, class);
            shape.validate(&size).expect("generated shapes are valid");
            let (lo, hi): ([f64; 3], [f64; 3]) = match class {
                LitterClass::Can => ([0.064, 0.064, 0.118], [0.068, 0.068, 0.126]),
                LitterClass::FlattenedCan => ([0.075, 0.012, 0.095], [0.1, 0.03, 0.122]),
                LitterClass::Bottle => ([0.06, 0.06, 0.2], [0.075, 0.075, 0.25]),
                LitterClass::Box => ([0.05; 3], [0.2; 3]),
                LitterClass::Crumpled => ([0.04, 0.04, 0.015], [0.12, 0.12, 0.05]),
                _ => unreachable!("a class added without a size range in this test"),
            };
            for k in 0..3 {
                assert!(size[k] >= lo[k] && size[k] <= hi[k], "{class:?} size {size:?}");
            }
        }
    }
}

/// Points inside two objects at once, sampled on a 3 mm grid over the overlap of their
/// axis-aligned bounding boxes (no overlap: no shared point).
fn shared_points(a: &SceneObject, b: &SceneObject) -> usize {
    let aabb = |o: &SceneObject| {
        let corners = o.corners_in_base();
        (
            corners
                .iter()
                .fold(Vector3::repeat(f64::INFINITY), |m, c| m.inf(&c.coords)),
            corners
                .iter()
                .fold(Vector3::repeat(f64::NEG_INFINITY), |m, c| m.sup(&c.coords)),
        )
    };
    let ((lo_a, hi_a), (lo_b, hi_b)) = (aabb(a), aabb(b));
    let (lo, hi) = (lo_a.sup(&lo_b), hi_a.inf(&hi_b));
    if (0..3).any(|k| lo[k] > hi[k]) {
        return 0;
    }
    let n = ((hi - lo) / 0.003).map(|x| x.ceil() as usize + 1);
    let mut count = 0;
    for i in 0..n.x {
        for j in 0..n.y {
            for k in 0..n.z {
                let p = Point3::from(lo + Vector3::new(i as f64, j as f64, k as f64) * 0.003);
                if a.contains_point_in_base(&p) && b.contains_point_in_base(&p) {
                    count += 1;
                }
            }
        }
    }
    count
}

#[test]
fn generated_objects_rest_on_the_ground_in_view_and_apart() {
    for seed in [1u64, 2, 3] {
        let config = SimConfig {
            seed,
            object_count: 10,
            realtime: false,
            ground_z_m: -0.03,
            base_from_camera: [0.45, 0.15, 0.67, 2.88, 0.0, 0.0],
            ..SimConfig::default()
        };
        let scene = config.build_scene().expect("ten objects fit");
        assert_eq!(scene.objects.len(), 10);
        let camera_from_base = config.base_from_camera_pose().inverse();
        let k = config.intrinsics;
        for o in &scene.objects {
            let min_z = o
                .corners_in_base()
                .iter()
                .map(|c| c.z)
                .fold(f64::INFINITY, f64::min);
            assert!(
                (min_z - config.ground_z_m).abs() < 1e-9,
                "object {} bottom at {min_z}",
                o.id
            );
            // Some point of the solid itself lies within 1 mm of the ground.
            let c = o.base_from_object.translation.vector;
            let touches = (-20..=20).any(|i| {
                (-20..=20).any(|j| {
                    let p = Point3::new(
                        c.x + i as f64 * 0.005,
                        c.y + j as f64 * 0.005,
                        config.ground_z_m + 0.001,
                    );
                    o.contains_point_in_base(&p)
                })
            });
            assert!(touches, "object {} ({:?}) floats above the ground", o.id, o.class);
            for corner in o.corners_in_base() {
                let p = camera_from_base * corner;
                let (u, v) = (k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy);
                assert!(
                    p.z > 0.0 && u >= 10.0 && v >= 10.0 && u <= 629.0 && v <= 469.0,
                    "object {} out of view",
                    o.id
                );
            }
        }
        for (i, a) in scene.objects.iter().enumerate() {
            for b in &scene.objects[i + 1..] {
                assert_eq!(
                    shared_points(a, b),
                    0,
                    "seed {seed}: objects {} and {} interpenetrate",
                    a.id,
                    b.id
                );
            }
        }
        let classes: std::collections::HashSet<_> = scene.objects.iter().map(|o| o.class).collect();
        assert!(classes.len() >= 3, "seed {seed}: only {classes:?}");
    }
}

#[test]
fn touching_is_allowed_with_zero_gap_and_generation_reports_when_objects_do_not_fit() {
    let dense = SimConfig {
        object_count: 14,
        min_gap_m: 0.0,
        realtime: false,
        base_from_camera: [0.45, 0.15, 0.9, 2.88, 0.0, 0.0],
        ..SimConfig::default()
    };
    let scene = dense.build_scene().expect("fits");
    assert_eq!(scene.objects.len(), 14);
    for (i, a) in scene.objects.iter().enumerate() {
        for b in &scene.objects[i + 1..] {
            assert_eq!(
                shared_points(a, b),
                0,
                "objects {} and {} interpenetrate",
                a.id,
                b.id
            );
        }
    }
    let crowded = SimConfig {
        object_count: 60,
        ..dense
    };
    let err = crowded.build_scene().expect_err("sixty objects do not fit");
    assert!(err.to_string().contains("sim.object_count = 60"), "{err}");
}

#[test]
fn clustered_scenes_gather_objects_round_the_first_without_interpenetration() {
    let config = SimConfig {
        seed: 2,
        object_count: 5,
        min_gap_m: 0.0,
        cluster_radius_m: Some(0.15),
        realtime: false,
        ..SimConfig::default()
    };
    let scene = config.build_scene().expect("five objects fit in the cluster");
    assert_eq!(scene.objects.len(), 5);
    let centre = scene.objects[0].base_from_object.translation.vector.xy();
    for o in &scene.objects {
        let d = (o.base_from_object.translation.vector.xy() - centre).norm();
        assert!(
            d <= 0.15 + 1e-12,
            "object {} is {d} m from the cluster centre",
            o.id
        );
    }
    for (i, a) in scene.objects.iter().enumerate() {
        for b in &scene.objects[i + 1..] {
            assert_eq!(
                shared_points(a, b),
                0,
                "objects {} and {} interpenetrate",
                a.id,
                b.id
            );
        }
    }
    let spread = SimConfig {
        cluster_radius_m: None,
        ..config
    };
    let spread = spread.build_scene().expect("fits");
    let extent = |s: &pickcell_camera::sim::Scene| {
        let c = s.objects[0].base_from_object.translation.vector.xy();
        s.objects
            .iter()
            .map(|o| (o.base_from_object.translation.vector.xy() - c).norm())
            .fold(0.0f64, f64::max)
    };
    assert!(
        extent(&spread) > 0.15,
        "the unclustered scene should spread wider"
    );
}

#[test]
fn scenes_round_trip_through_json() {
    let scene = SimConfig {
        seed: 4,
        object_count: 6,
        realtime: false,
        ..SimConfig::default()
    }
    .build_scene()
    .expect("fits");
    let text = serde_json::to_string(&scene).expect("serialises");
    let back: pickcell_camera::sim::Scene = serde_json::from_str(&text).expect("reads back");
    assert_eq!(back.objects.len(), scene.objects.len());
    for (a, b) in back.objects.iter().zip(&scene.objects) {
        assert_eq!((a.id, a.class), (b.id, b.class));
        // serde_json's default float parsing may differ from the written value by one ulp.
        match (&a.shape, &b.shape) {
            (Shape::Prism { polygon: pa }, Shape::Prism { polygon: pb }) => {
                assert_eq!(pa.len(), pb.len());
                for (va, vb) in pa.iter().zip(pb) {
                    assert!((va[0] - vb[0]).abs() < 1e-15 && (va[1] - vb[1]).abs() < 1e-15);
                }
            }
            (Shape::Bottle { neck_ratio: na, .. }, Shape::Bottle { neck_ratio: nb, .. }) => {
                assert!((na - nb).abs() < 1e-15)
            }
            (sa, sb) => assert_eq!(sa, sb),
        }
        assert!((a.size_m - b.size_m).norm() < 1e-15);
        assert!((a.base_from_object.to_homogeneous() - b.base_from_object.to_homogeneous()).norm() < 1e-12);
    }
    let bad = r#"{ "ground_z_m": 0.0, "objects": [ { "id": 1, "class": "can", "shape": { "kind": "cone" },
                   "base_from_object": { "rotation": [0, 0, 0, 1], "translation": [0, 0, 0] }, "size_m": [0.1, 0.1, 0.1] } ] }"#;
    let err = serde_json::from_str::<pickcell_camera::sim::Scene>(bad).expect_err("unknown shape kind");
    assert!(err.to_string().contains("cone"), "{err}");
}
