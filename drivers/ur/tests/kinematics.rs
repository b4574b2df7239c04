//! Kinematics: FK(IK(p)) round trips on seeded random poses for every DH set, every returned
//! solution checked by FK, the nearest-solution choice against brute force over all solutions
//! and their 2π-equivalents, unreachable and singular poses, and pose-vector round trips.
//!
//! Tolerances: 1e-9 m in position and 1e-9 rad in rotation (the angle of the relative rotation).

use std::f64::consts::{PI, TAU};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use pickcell_ur::arm::Joints;
use pickcell_ur::kinematics::{
    DhParams, IkError, JointLimits, UrKinematics, forward, inverse_all, isometry_to_pose_vector,
    joint_distance_sq, pose_vector_to_isometry,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TOL: f64 = 1e-9;

fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let position = (a.translation.vector - b.translation.vector).norm();
    let rotation = a.rotation.angle_to(&b.rotation);
    (position, rotation)
}

fn assert_same_pose(a: &Isometry3<f64>, b: &Isometry3<f64>, what: &str) {
    let (dp, dr) = pose_error(a, b);
    assert!(
        dp < TOL && dr < TOL,
        "{what}: position error {dp:e} m, rotation error {dr:e} rad"
    );
}

fn random_joints(rng: &mut ChaCha8Rng) -> Joints {
    std::array::from_fn(|_| rng.random_range(-PI..PI))
}

/// Random joints whose pose is at least a little away from the wrist, shoulder and elbow
/// singularities (where the closed form loses digits), in every branch.
fn random_regular_joints(rng: &mut ChaCha8Rng, dh: &DhParams) -> Joints {
    for _ in 0..1000 {
        let q = random_joints(rng);
        if q[4].sin().abs() < 0.05 || q[2].sin().abs() < 0.05 {
            continue;
        }
        let pose = forward(dh, &q);
        let p05 = pose.translation.vector - (pose.rotation * Vector3::z()) * dh.d_m[5];
        let in_plane = (p05.x.hypot(p05.y).powi(2) - dh.d_m[3].powi(2)).max(0.0).sqrt();
        if in_plane < 0.02 {
            continue;
        }
        // The other shoulder branch's wrist must also be regular.
        if let Ok(all) = inverse_all(dh, &pose)
            && all
                .iter()
                .all(|s| s.q[4].sin().abs() > 0.01 && s.q[2].sin().abs() > 0.01)
        {
            return q;
        }
    }
    panic!("no regular joints in 1000 draws");
}

#[test]
fn fk_of_every_solution_is_the_pose_for_all_dh_sets() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for (name, dh) in DhParams::ALL {
        let mut found_eight = 0;
        for _ in 0..300 {
            let q = random_regular_joints(&mut rng, &dh);
            let pose = forward(&dh, &q);
            let solutions = inverse_all(&dh, &pose).unwrap_or_else(|e| panic!("{name} {q:?}: {e}"));
            assert!(!solutions.is_empty() && solutions.len() <= 8);
            if solutions.len() == 8 {
                found_eight += 1;
            }
            for s in &solutions {
                assert!(
                    s.q.iter().all(|v| *v > -PI - 1e-12 && *v <= PI + 1e-12),
                    "{:?}",
                    s.q
                );
                assert_same_pose(&forward(&dh, &s.q), &pose, &format!("{name} branch {}", s.branch));
            }
            // Branches are distinct.
            let mut branches: Vec<u8> = solutions.iter().map(|s| s.branch).collect();
            branches.dedup();
            assert_eq!(branches.len(), solutions.len());
            // The joints the pose came from are among the solutions (up to 2π).
            let found = solutions.iter().any(|s| {
                s.q.iter().zip(&q).all(|(a, b)| {
                    let d = (a - b).rem_euclid(TAU);
                    d.min(TAU - d) < 1e-7
                })
            });
            assert!(found, "{name}: source joints {q:?} not among {solutions:?}");
        }
        assert!(
            found_eight > 100,
            "{name}: only {found_eight} of 300 poses had all 8 solutions"
        );
    }
}

#[test]
fn inverse_round_trips_fk_within_1e9() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (name, dh) in DhParams::ALL {
        let kin = UrKinematics::new(dh).expect("built-in DH sets have the UR structure");
        for _ in 0..500 {
            let q = random_regular_joints(&mut rng, &dh);
            let current = random_joints(&mut rng);
            let pose = kin.forward(&q);
            let solved = kin
                .inverse(&pose, &current)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(kin.limits().contains(&solved));
            assert_same_pose(&kin.forward(&solved), &pose, name);
        }
    }
}

#[test]
fn inverse_near_the_source_joints_gives_them_back() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let kin = UrKinematics::new(DhParams::UR5E).expect("UR5e");
    for _ in 0..200 {
        let q = random_regular_joints(&mut rng, &DhParams::UR5E);
        let near: Joints = std::array::from_fn(|j| q[j] + rng.random_range(-0.01..0.01));
        let solved = kin.inverse(&kin.forward(&q), &near).expect("reachable");
        for j in 0..6 {
            assert!(
                (solved[j] - q[j]).abs() < 1e-8,
                "joint {j}: {} vs {}",
                solved[j],
                q[j]
            );
        }
    }
}

/// Brute force: every raw solution, every combination of 2π-equivalents k ∈ -2..=2 (covering ±5π,
/// beyond every limit used here) within the
/// limits, the least sum of squared differences.
fn brute_force_nearest(
    dh: &DhParams,
    limits: &JointLimits,
    pose: &Isometry3<f64>,
    current: &Joints,
) -> Option<(f64, Joints)> {
    let mut best: Option<(f64, Joints)> = None;
    for s in inverse_all(dh, pose).ok()? {
        for code in 0..5usize.pow(6) {
            let mut q = s.q;
            let mut c = code;
            for v in &mut q {
                *v += ((c % 5) as f64 - 2.0) * TAU;
                c /= 5;
            }
            if !limits.contains(&q) {
                continue;
            }
            let d = joint_distance_sq(&q, current);
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, q));
            }
        }
    }
    best
}

#[test]
fn nearest_solution_matches_brute_force() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let limit_sets = [
        JointLimits::default(),
        JointLimits::new([-PI, 0.0, -PI, -TAU, -1.0, -10.0], [PI, TAU, PI, TAU, 4.0, 10.0]).expect("valid"),
        JointLimits::new([-0.5 * PI; 6], [1.5 * PI; 6]).expect("valid"),
    ];
    for limits in limit_sets {
        for (name, dh) in [("ur5e", DhParams::UR5E), ("ur10", DhParams::UR10)] {
            let kin = UrKinematics::with_limits(dh, limits).expect("valid");
            for _ in 0..15 {
                let q = random_regular_joints(&mut rng, &dh);
                let current: Joints =
                    std::array::from_fn(|j| rng.random_range(limits.lower_rad[j]..limits.upper_rad[j]));
                let pose = forward(&dh, &q);
                let brute = brute_force_nearest(&dh, &limits, &pose, &current);
                match (kin.inverse(&pose, &current), brute) {
                    (Ok(solved), Some((best_d, best_q))) => {
                        let d = joint_distance_sq(&solved, &current);
                        assert!((d - best_d).abs() < 1e-9, "{name}: {d} vs brute force {best_d}");
                        for j in 0..6 {
                            assert!((solved[j] - best_q[j]).abs() < 1e-9, "{name} joint {j}");
                        }
                    }
                    (Err(IkError::OutsideJointLimits { .. }), None) => {}
                    (got, brute) => panic!("{name}: inverse {got:?}, brute force {brute:?}"),
                }
            }
        }
    }
}

#[test]
fn solutions_are_wrapped_into_limits() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    // Joint 0 only in [0, 2π], joint 5 only in [π/2, 5π/2]: negative raw angles must move up.
    let limits = JointLimits::new(
        [0.0, -TAU, -TAU, -TAU, -TAU, HALF_PI_F],
        [TAU, TAU, TAU, TAU, TAU, 2.5 * PI],
    )
    .expect("valid");
    let kin = UrKinematics::with_limits(DhParams::UR5, limits).expect("valid");
    for _ in 0..100 {
        let q = random_regular_joints(&mut rng, &DhParams::UR5);
        let pose = kin.forward(&q);
        let raw = inverse_all(&DhParams::UR5, &pose).expect("reachable");
        let wrapped = kin.solutions(&pose).expect("reachable");
        assert_eq!(
            wrapped.len(),
            raw.len(),
            "every solution has an equivalent within these limits"
        );
        for s in &wrapped {
            assert!(limits.contains(s), "{s:?} outside the limits");
            assert_same_pose(&kin.forward(s), &pose, "wrapped solution");
        }
    }
}

const HALF_PI_F: f64 = std::f64::consts::FRAC_PI_2;

#[test]
fn limits_that_exclude_every_solution_error_with_the_pose() {
    // Joint 1 pinned to a sliver no solution of this pose reaches.
    let limits = JointLimits::new(
        [-TAU, 3.0, -TAU, -TAU, -TAU, -TAU],
        [TAU, 3.0001, TAU, TAU, TAU, TAU],
    )
    .expect("valid");
    let kin = UrKinematics::with_limits(DhParams::UR5E, limits).expect("valid");
    let q = [0.3, -1.2, 1.4, -1.7, -1.5, 0.2];
    let pose = kin.forward(&q);
    match kin.inverse(&pose, &q) {
        Err(IkError::OutsideJointLimits { pose: p, solutions }) => {
            assert_eq!(solutions, 8);
            assert_same_pose(&pose_vector_to_isometry(&p), &pose, "error carries the pose");
        }
        other => panic!("expected OutsideJointLimits, got {other:?}"),
    }
    assert!(matches!(
        kin.solutions(&pose),
        Err(IkError::OutsideJointLimits { .. })
    ));
}

#[test]
fn unreachable_poses_error_with_the_pose() {
    let kin = UrKinematics::new(DhParams::UR5E).expect("UR5e");
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI);
    let cases = [
        // Far beyond the arm's reach.
        Isometry3::from_parts(Translation3::new(3.0, 0.5, 0.2), down),
        // Just beyond: 0.425 + 0.3922 + wrist, stretched flat along x at the shoulder height.
        Isometry3::from_parts(Translation3::new(1.2, 0.0, 0.1625), down),
        // On the base axis, inside the shoulder offset cylinder.
        Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.6), down),
    ];
    for pose in cases {
        match kin.inverse(&pose, &[0.0; 6]) {
            Err(IkError::OutOfReach { pose: p, reason }) => {
                assert!(!reason.is_empty());
                assert_same_pose(&pose_vector_to_isometry(&p), &pose, "error carries the pose");
            }
            other => panic!("expected OutOfReach for {pose:?}, got {other:?}"),
        }
    }
}

#[test]
fn wrist_singular_poses_error() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    for (name, dh) in DhParams::ALL {
        for _ in 0..20 {
            let mut q = random_joints(&mut rng);
            q[4] = if rng.random_bool(0.5) { 0.0 } else { PI };
            let pose = forward(&dh, &q);
            match inverse_all(&dh, &pose) {
                Err(IkError::WristSingularity { sin_theta5, pose: p }) => {
                    assert!(sin_theta5 < 1e-6);
                    assert_same_pose(&pose_vector_to_isometry(&p), &pose, "error carries the pose");
                }
                // A pose can also be out of the shoulder's reach; never a solution.
                Err(IkError::ShoulderSingularity { .. }) => {}
                other => panic!("{name} {q:?}: expected a wrist singularity, got {other:?}"),
            }
        }
        // A little away from it the pose solves.
        let q = [0.4, -1.0, 1.2, -1.5, 1e-3, 0.7];
        let solutions = inverse_all(&dh, &forward(&dh, &q)).expect("regular enough");
        for s in &solutions {
            let (dp, dr) = pose_error(&forward(&dh, &s.q), &forward(&dh, &q));
            // Near the singularity the closed form loses digits in θ4/θ6 (~eps / sin θ5).
            assert!(dp < 1e-8 && dr < 1e-8, "{name}: {dp:e} {dr:e}");
        }
    }
}

#[test]
fn shoulder_singular_poses_error() {
    for (name, dh) in DhParams::ALL {
        let (a2, a3, d5) = (dh.a_m[1], dh.a_m[2], dh.d_m[4]);
        // Put the wrist centre's in-plane horizontal offset a2 c2 + a3 c23 + d5 s234 at zero:
        // θ234 = 0 and a2 cos θ2 + a3 cos(θ2 + θ3) = 0.
        let t3: f64 = 1.0;
        let (aa, bb) = (a2 + a3 * t3.cos(), -a3 * t3.sin());
        let t2 = (-aa).atan2(bb);
        let q = [0.3, t2, t3, -t2 - t3, 0.8, -0.4];
        let pose = forward(&dh, &q);
        match inverse_all(&dh, &pose) {
            Err(IkError::ShoulderSingularity { distance_m, .. }) => assert!(distance_m < 1e-6),
            other => panic!("{name}: expected a shoulder singularity, got {other:?}"),
        }
        assert!(d5 > 0.0);
        // 5 mm away from it the pose solves.
        let q_off = [0.3, t2, t3, -t2 - t3 + 0.05, 0.8, -0.4];
        let pose_off = forward(&dh, &q_off);
        let solutions = inverse_all(&dh, &pose_off).unwrap_or_else(|e| panic!("{name}: {e}"));
        for s in &solutions {
            assert_same_pose(&forward(&dh, &s.q), &pose_off, name);
        }
    }
}

#[test]
fn stretched_elbow_still_solves() {
    // θ3 = 0: the elbow at full stretch, the two elbow branches coincide. The closed form
    // loses half its digits in acos near 1, hence 1e-7 here instead of 1e-9.
    for (name, dh) in DhParams::ALL {
        let q = [0.2, -0.3, 0.0, -1.0, 0.9, 0.1];
        let pose = forward(&dh, &q);
        let solutions = inverse_all(&dh, &pose).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(
            solutions.iter().any(|s| s.q[2].abs() < 1e-6),
            "{name}: {solutions:?}"
        );
        for s in &solutions {
            let (dp, dr) = pose_error(&forward(&dh, &s.q), &pose);
            assert!(dp < 1e-7 && dr < 1e-7, "{name}: {dp:e} m {dr:e} rad");
        }
    }
}

#[test]
fn tcp_variant_round_trips() {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let flange_from_tcp = pose_vector_to_isometry(&[0.01, -0.02, 0.15, 0.0, 0.3, 0.0]);
    let kin = UrKinematics::new(DhParams::UR5E)
        .expect("UR5e")
        .with_tcp(flange_from_tcp);
    for _ in 0..200 {
        let q = random_regular_joints(&mut rng, &DhParams::UR5E);
        let base_from_tcp = kin.forward_tcp(&q);
        assert_same_pose(
            &(kin.forward(&q) * flange_from_tcp),
            &base_from_tcp,
            "forward_tcp",
        );
        let solved = kin.inverse_tcp(&base_from_tcp, &q).expect("reachable");
        assert_same_pose(&kin.forward_tcp(&solved), &base_from_tcp, "inverse_tcp");
        for j in 0..6 {
            assert!((solved[j] - q[j]).abs() < 1e-8);
        }
        for s in kin.solutions_tcp(&base_from_tcp).expect("reachable") {
            assert_same_pose(&kin.forward_tcp(&s), &base_from_tcp, "solutions_tcp");
        }
    }
}

#[test]
fn bad_inputs_are_errors() {
    let kin = UrKinematics::new(DhParams::UR5E).expect("UR5e");
    let nan_pose = pose_vector_to_isometry(&[f64::NAN, 0.0, 0.3, 0.0, 0.0, 0.0]);
    assert!(matches!(
        kin.inverse(&nan_pose, &[0.0; 6]),
        Err(IkError::NonFinite { what: "pose", .. })
    ));
    let pose = kin.forward(&[0.3, -1.2, 1.4, -1.7, -1.5, 0.2]);
    let nan_q = [0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0];
    assert!(matches!(
        kin.inverse(&pose, &nan_q),
        Err(IkError::NonFinite {
            what: "current joints",
            ..
        })
    ));
    let bad = JointLimits {
        lower_rad: [0.0, 1.0, 0.0, f64::NAN, 0.0, 0.0],
        upper_rad: [1.0, 0.5, 1.0, 1.0, 1.0, 1.0],
    };
    let problems = bad.problems();
    assert_eq!(problems.len(), 2);
    assert!(matches!(problems[0], IkError::InvalidLimits { joint: 1, .. }));
    assert!(matches!(problems[1], IkError::InvalidLimits { joint: 3, .. }));
    assert!(UrKinematics::with_limits(DhParams::UR5E, bad).is_err());
    let mut calibrated = DhParams::UR5E;
    calibrated.alpha_rad[1] = 1e-4;
    assert!(matches!(
        UrKinematics::new(calibrated),
        Err(IkError::NotUrStructure { .. })
    ));
    assert!(matches!(
        inverse_all(&calibrated, &pose),
        Err(IkError::NotUrStructure { .. })
    ));
}

#[test]
fn error_messages_name_the_pose() {
    let kin = UrKinematics::new(DhParams::UR5E).expect("UR5e");
    let pose = pose_vector_to_isometry(&[3.0, 0.5, 0.2, PI, 0.0, 0.0]);
    let text = kin
        .inverse(&pose, &[0.0; 6])
        .expect_err("out of reach")
        .to_string();
    assert!(
        text.contains("x 3.0000 m") && text.contains("out of reach"),
        "{text}"
    );
}

#[test]
fn pose_vector_round_trips() {
    let mut rng = ChaCha8Rng::seed_from_u64(19);
    let mut cases: Vec<[f64; 6]> = Vec::new();
    for _ in 0..2000 {
        let axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        )
        .normalize();
        let angle = match rng.random_range(0..4) {
            0 => rng.random_range(0.0..1e-7),      // near 0
            1 => PI - rng.random_range(0.0..1e-7), // near π, below
            _ => rng.random_range(0.0..PI),
        };
        let r = axis * angle;
        cases.push([
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            r.x,
            r.y,
            r.z,
        ]);
    }
    cases.push([0.1, 0.2, 0.3, 0.0, 0.0, 0.0]);
    cases.push([0.0, 0.0, 0.0, 1e-300, 0.0, 0.0]);
    for v in cases {
        let iso = pose_vector_to_isometry(&v);
        let back = isometry_to_pose_vector(&iso);
        for i in 0..6 {
            assert!((back[i] - v[i]).abs() < 1e-9, "{v:?} -> {back:?}");
        }
        // And the rotation agrees with nalgebra's own axis-angle construction.
        let reference = UnitQuaternion::from_scaled_axis(Vector3::new(v[3], v[4], v[5]));
        assert!(iso.rotation.angle_to(&reference) < 1e-12);
    }
}

#[test]
fn pose_vector_at_pi_and_beyond_gives_the_same_rotation() {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    for _ in 0..500 {
        let axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        )
        .normalize();
        let angle = match rng.random_range(0..3) {
            0 => PI,
            1 => PI + rng.random_range(0.0..1e-7),
            _ => rng.random_range(PI..3.0 * PI),
        };
        let r = axis * angle;
        let v = [0.0, 0.0, 0.0, r.x, r.y, r.z];
        let iso = pose_vector_to_isometry(&v);
        let back = isometry_to_pose_vector(&iso);
        let norm = Vector3::new(back[3], back[4], back[5]).norm();
        assert!(norm <= PI + 1e-12, "rotation vector longer than π: {norm}");
        assert!(pose_vector_to_isometry(&back).rotation.angle_to(&iso.rotation) < 1e-9);
    }
    // Isometry → vector → isometry for random rotations, including ones near π.
    for _ in 0..2000 {
        let q = UnitQuaternion::from_euler_angles(
            rng.random_range(-PI..PI),
            rng.random_range(-PI..PI),
            rng.random_range(-PI..PI),
        );
        let iso = Isometry3::from_parts(Translation3::new(0.4, -0.2, 0.1), q);
        let back = pose_vector_to_isometry(&isometry_to_pose_vector(&iso));
        assert_same_pose(&back, &iso, "isometry round trip");
    }
}
