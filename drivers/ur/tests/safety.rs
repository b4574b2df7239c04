//! Safety wrappers against `FakeArm`: every rule refuses with nothing sent to the inner arm,
//! and lets through what is within it; the stop latch and re-arm; stop never refused; the
//! config's validation and serde; the full stack from `SafetyConfig::wrap`.

use std::sync::Arc;
use std::time::Duration;

use pickcell_ur::arm::{Arm, ArmError, MotionParams, RobotMode, SafetyMode};
use pickcell_ur::fake::{ArmCommand, FakeArm, MotionFault};
use pickcell_ur::kinematics::{DhParams, JointLimits, UrKinematics, isometry_to_pose_vector};
use pickcell_ur::safety::{
    Clock, JointLimitGuard, ManualClock, SafetyConfig, SpeedLimiter, SpeedLimits, StateGuard, WorkspaceBox,
    WorkspaceGuard,
};

const HOME: [f64; 6] = [0.0, -1.2, 1.4, -1.77, -1.57, 0.0];
const OK: MotionParams = MotionParams {
    speed: 0.2,
    acceleration: 0.5,
    blend_m: 0.0,
};
const MAX_AGE: Duration = Duration::from_millis(100);

fn kinematics() -> UrKinematics {
    UrKinematics::new(DhParams::UR5E).expect("UR5e")
}

fn fake_at(q: [f64; 6], clock: &Arc<ManualClock>) -> FakeArm {
    let arm = FakeArm::new().with_clock(clock.clone());
    arm.update_state(|s| s.actual_q = q);
    arm.with_kinematics(kinematics())
}

fn clock() -> Arc<ManualClock> {
    Arc::new(ManualClock::new(Duration::from_secs(100)))
}

fn guard(arm: FakeArm, clock: &Arc<ManualClock>) -> StateGuard<FakeArm> {
    let clock: Arc<dyn Clock> = clock.clone();
    StateGuard::new(arm, clock, MAX_AGE)
}

fn home_pose(arm: &FakeArm) -> [f64; 6] {
    arm.state().expect("state").actual_tcp_pose
}

fn assert_refused<T: std::fmt::Debug>(result: Result<T, ArmError>, needle: &str) {
    match result {
        Err(ArmError::Refused { reason }) => assert!(reason.contains(needle), "`{reason}` lacks `{needle}`"),
        other => panic!("expected a refusal mentioning `{needle}`, got {other:?}"),
    }
}

// ---- StateGuard ----

#[tokio::test]
async fn fresh_running_state_lets_motions_through() {
    let clock = clock();
    let g = guard(fake_at(HOME, &clock), &clock);
    g.move_j(HOME, OK).expect("sent").wait().await.expect("done");
    assert_eq!(g.inner().motions().len(), 1);
}

#[tokio::test]
async fn stale_state_refuses_motions_and_sends_nothing() {
    let clock = clock();
    let arm = fake_at(HOME, &clock);
    arm.set_stale(true);
    clock.advance(Duration::from_millis(150));
    let g = guard(arm, &clock);
    match g.move_j(HOME, OK) {
        Err(ArmError::Stale { age }) => assert_eq!(age, Duration::from_millis(150)),
        other => panic!("expected Stale, got {other:?}"),
    }
    assert!(g.move_l(home_pose(g.inner()), OK).is_err());
    assert!(g.inner().motions().is_empty());
    // Just within the limit is fine.
    g.inner().set_stale(false);
    g.inner().set_stale(true);
    clock.advance(MAX_AGE);
    g.move_j(HOME, OK)
        .expect("age exactly at the limit")
        .wait()
        .await
        .expect("done");
}

#[tokio::test]
async fn not_running_or_not_normal_refuses_motions() {
    let clock = clock();
    let g = guard(fake_at(HOME, &clock), &clock);
    g.inner().update_state(|s| s.robot_mode = RobotMode::Idle);
    assert_refused(g.move_j(HOME, OK), "Idle");
    g.inner().update_state(|s| {
        s.robot_mode = RobotMode::Running;
        s.safety_mode = SafetyMode::Reduced;
    });
    assert_refused(g.move_l(home_pose(g.inner()), OK), "Reduced");
    assert!(g.inner().motions().is_empty());
    assert!(g.latched().is_none(), "reduced mode is no stop: no latch");
}

#[tokio::test]
async fn a_stop_seen_in_the_state_latches_until_rearm() {
    let clock = clock();
    let g = guard(fake_at(HOME, &clock), &clock);
    g.inner().update_state(|s| {
        s.safety_mode = SafetyMode::ProtectiveStop;
        s.safety_status_bits = 1 << 2;
    });
    assert!(g.move_j(HOME, OK).is_err());
    assert!(g.latched().expect("latched").contains("protective stop"));
    // The operator clears the stop on the pendant: still latched.
    g.inner().update_state(|s| {
        s.safety_mode = SafetyMode::Normal;
        s.safety_status_bits = 1;
    });
    assert_refused(g.move_j(HOME, OK), "latched");
    assert_refused(g.set_digital_out(0, true), "latched");
    assert!(g.inner().commands().is_empty(), "nothing sent while latched");
    g.rearm().expect("fresh RUNNING/NORMAL state");
    assert!(g.latched().is_none());
    g.move_j(HOME, OK).expect("sent").wait().await.expect("done");
    g.set_digital_out(0, true).expect("outputs work again");
}

#[tokio::test]
async fn emergency_stop_bit_alone_latches() {
    let clock = clock();
    let g = guard(fake_at(HOME, &clock), &clock);
    g.inner().update_state(|s| s.safety_status_bits = 1 << 7);
    let _ = g.state().expect("state");
    assert!(g.latched().expect("latched").contains("emergency stop"));
}

#[tokio::test(start_paused = true)]
async fn a_stop_in_a_motion_outcome_latches_and_rearm_needs_a_clean_fresh_state() {
    for fault in [MotionFault::ProtectiveStop, MotionFault::EmergencyStop] {
        let clock = clock();
        let g = guard(fake_at(HOME, &clock), &clock);
        g.inner().inject_motion_fault(fault, Duration::from_millis(200));
        let outcome = g.move_j(HOME, OK).expect("sent").wait().await;
        assert!(
            matches!(outcome, Err(ArmError::ProtectiveStop | ArmError::EmergencyStop)),
            "{outcome:?}"
        );
        assert!(g.latched().is_some(), "{fault:?} latched");
        g.inner().clear_commands();

        // Still in the stop: re-arm refused.
        assert_refused(g.rearm(), "still shows");
        // Cleared but stale: re-arm refused.
        g.inner().update_state(|s| {
            s.safety_mode = SafetyMode::Normal;
            s.safety_status_bits = 1;
        });
        g.inner().set_stale(true);
        clock.advance(Duration::from_secs(1));
        assert!(matches!(g.rearm(), Err(ArmError::Stale { .. })));
        g.inner().set_stale(false);
        // Fresh but not running: refused.
        g.inner().update_state(|s| s.robot_mode = RobotMode::Idle);
        assert_refused(g.rearm(), "Idle");
        assert!(g.latched().is_some());
        assert_refused(g.move_j(HOME, OK), "latched");
        assert!(g.inner().motions().is_empty());
        // Running, normal, fresh: re-armed.
        g.inner().update_state(|s| s.robot_mode = RobotMode::Running);
        g.rearm().expect("re-arms");
        g.move_j(HOME, OK).expect("sent").wait().await.expect("done");
    }
}

#[tokio::test]
async fn stop_is_never_refused() {
    let clock = clock();
    let g = guard(fake_at(HOME, &clock), &clock);
    g.inner().update_state(|s| {
        s.robot_mode = RobotMode::Idle;
        s.safety_mode = SafetyMode::ProtectiveStop;
    });
    g.inner().set_stale(true);
    clock.advance(Duration::from_secs(10));
    let _ = g.move_j(HOME, OK);
    assert!(g.latched().is_some());
    g.stop(2.0).expect("stop passes a latched, stale, stopped guard");
    assert_eq!(g.inner().commands(), [ArmCommand::Stop { deceleration: 2.0 }]);

    // And through every wrapper of the full stack.
    let arm = fake_at(HOME, &clock);
    let safe = config(&arm)
        .wrap(arm.clone(), kinematics(), clock.clone())
        .expect("valid");
    arm.update_state(|s| s.safety_mode = SafetyMode::RobotEmergencyStop);
    let _ = safe.move_j(HOME, OK);
    safe.stop(4.0).expect("stop");
    assert_eq!(arm.commands(), [ArmCommand::Stop { deceleration: 4.0 }]);
}

// ---- SpeedLimiter ----

fn limits() -> SpeedLimits {
    SpeedLimits {
        max_joint_speed_rad_s: 1.0,
        max_joint_acceleration_rad_s2: 2.0,
        max_tcp_speed_m_s: 0.25,
        max_tcp_acceleration_m_s2: 1.0,
        max_blend_m: 0.02,
    }
}

#[tokio::test]
async fn speed_caps_refuse_above_and_pass_at_the_cap() {
    let clock = clock();
    let arm = fake_at(HOME, &clock);
    let s = SpeedLimiter::new(arm.clone(), limits());
    let pose = home_pose(&arm);
    let p = |speed, acceleration, blend_m| MotionParams {
        speed,
        acceleration,
        blend_m,
    };
    assert_refused(
        s.move_j(HOME, p(1.5, 1.0, 0.0)),
        "speed 1.5 rad/s above the cap 1 rad/s",
    );
    assert_refused(s.move_j(HOME, p(0.5, 3.0, 0.0)), "acceleration 3 rad/s² above");
    assert_refused(
        s.move_l(pose, p(0.3, 0.5, 0.0)),
        "speed 0.3 m/s above the cap 0.25 m/s",
    );
    assert_refused(s.move_l(pose, p(0.2, 1.5, 0.0)), "acceleration 1.5 m/s²");
    assert_refused(s.move_l(pose, p(0.2, 0.5, 0.05)), "blend 0.05 m");
    assert_refused(s.move_j(HOME, p(f64::NAN, 1.0, 0.0)), "finite");
    assert_refused(s.move_j(HOME, p(0.0, 1.0, 0.0)), "positive");
    assert_refused(s.move_l(pose, p(0.1, 0.5, -0.01)), "blend not negative");
    // A moveL speed that is fine in m/s but would be checked against joint caps is not mixed up.
    assert!(arm.motions().is_empty(), "nothing sent");
    s.move_j(HOME, p(1.0, 2.0, 0.02))
        .expect("at the caps")
        .wait()
        .await
        .expect("done");
    s.move_l(pose, p(0.25, 1.0, 0.0))
        .expect("at the caps")
        .wait()
        .await
        .expect("done");
    assert_eq!(arm.motions().len(), 2);
}

// ---- JointLimitGuard ----

#[tokio::test]
async fn joint_limits_refuse_targets_and_movel_paths_outside_them() {
    let clock = clock();
    let arm = fake_at(HOME, &clock);
    let mut lower = [-std::f64::consts::TAU; 6];
    let mut upper = [std::f64::consts::TAU; 6];
    lower[0] = -0.5;
    upper[0] = 0.5;
    let limits = JointLimits::new(lower, upper).expect("valid");
    let g = JointLimitGuard::new(arm.clone(), kinematics(), limits, 0.01);
    let mut outside = HOME;
    outside[0] = 0.8;
    assert_refused(g.move_j(outside, OK), "joint 0 at 0.8000 rad outside its limits");
    assert_refused(g.move_j([f64::NAN; 6], OK), "not finite");
    // A moveL to the pose of the base turned by 1 rad needs joint 0 beyond 0.5.
    let far_pose = isometry_to_pose_vector(&kinematics().forward_tcp(&outside));
    assert_refused(g.move_l(far_pose, OK), "no solution within the joint limits");
    assert!(arm.motions().is_empty(), "nothing sent");
    // Within the limits both pass.
    let mut inside = HOME;
    inside[0] = 0.3;
    g.move_j(inside, OK).expect("inside").wait().await.expect("done");
    let mut near_pose = arm.state().expect("state").actual_tcp_pose;
    near_pose[2] -= 0.05;
    g.move_l(near_pose, OK)
        .expect("inside")
        .wait()
        .await
        .expect("done");
    assert_eq!(arm.motions().len(), 2);
}

#[tokio::test]
async fn movel_through_the_wrist_singularity_is_refused() {
    let clock = clock();
    // Wrist 2 near zero: a straight line that flips its sign passes θ5 = 0.
    let start = [0.0, -1.2, 1.4, -1.77, 0.15, 0.0];
    let end = [0.0, -1.2, 1.4, -1.77, -0.15, 0.0];
    let arm = fake_at(start, &clock);
    let g = JointLimitGuard::new(arm.clone(), kinematics(), JointLimits::default(), 0.002);
    let target = isometry_to_pose_vector(&kinematics().forward_tcp(&end));
    assert_refused(g.move_l(target, OK), "wrist singularity");
    assert!(arm.motions().is_empty());
}

// ---- WorkspaceGuard ----

fn workspace_around(points: &[[f64; 6]], margin: f64) -> WorkspaceBox {
    let mut min_m = [f64::INFINITY; 3];
    let mut max_m = [f64::NEG_INFINITY; 3];
    for p in points {
        for i in 0..3 {
            min_m[i] = min_m[i].min(p[i] - margin);
            max_m[i] = max_m[i].max(p[i] + margin);
        }
    }
    WorkspaceBox { min_m, max_m }
}

#[tokio::test]
async fn workspace_refuses_targets_outside_the_box() {
    let clock = clock();
    let arm = fake_at(HOME, &clock);
    let home = home_pose(&arm);
    let ws = workspace_around(&[home], 0.1);
    let g = WorkspaceGuard::new(arm.clone(), kinematics(), ws, 0.01, 0.02);
    let mut out = home;
    out[2] += 0.15;
    assert_refused(g.move_l(out, OK), "moveL target");
    let mut far_q = HOME;
    far_q[1] -= 0.4; // lifts the arm well out of a 10 cm box
    assert_refused(g.move_j(far_q, OK), "moveJ target");
    assert!(arm.motions().is_empty(), "nothing sent");
    let mut inside = home;
    inside[2] += 0.05;
    g.move_l(inside, OK).expect("inside").wait().await.expect("done");
    g.move_j(HOME, OK).expect("inside").wait().await.expect("done");
    assert_eq!(arm.motions().len(), 2);
}

#[tokio::test]
async fn workspace_checks_the_movej_path_not_only_its_ends() {
    let clock = clock();
    let kin = kinematics();
    let mut a = HOME;
    a[0] = -1.0;
    let mut b = HOME;
    b[0] = 1.0;
    let pa = isometry_to_pose_vector(&kin.forward_tcp(&a));
    let pb = isometry_to_pose_vector(&kin.forward_tcp(&b));
    let ws = workspace_around(&[pa, pb], 0.02);
    // The base turns through 0 on the way, where the TCP swings out of the box.
    let mid = isometry_to_pose_vector(&kin.forward_tcp(&HOME));
    let mid_point = nalgebra::Point3::new(mid[0], mid[1], mid[2]);
    assert!(!ws.contains(&mid_point), "precondition: the arc leaves the box");
    let arm = fake_at(a, &clock);
    let g = WorkspaceGuard::new(arm.clone(), kin, ws, 0.01, 0.02);
    assert_refused(g.move_j(b, OK), "moveJ path sample");
    assert!(arm.motions().is_empty());
}

#[tokio::test]
async fn workspace_refuses_a_movel_starting_outside() {
    let clock = clock();
    let arm = fake_at(HOME, &clock);
    let home = home_pose(&arm);
    let mut target = home;
    target[0] += 0.2;
    let ws = workspace_around(&[target], 0.05);
    let g = WorkspaceGuard::new(arm.clone(), kinematics(), ws, 0.01, 0.02);
    assert_refused(g.move_l(target, OK), "moveL path sample 0");
    assert!(arm.motions().is_empty());
}

#[tokio::test]
async fn workspace_follows_set_tcp() {
    let clock = clock();
    let arm = fake_at(HOME, &clock);
    let ws = workspace_around(&[home_pose(&arm)], 0.1);
    let g = WorkspaceGuard::new(arm.clone(), kinematics(), ws, 0.01, 0.02);
    g.move_j(HOME, OK)
        .expect("flange inside")
        .wait()
        .await
        .expect("done");
    g.set_tcp([0.0, 0.0, 0.3, 0.0, 0.0, 0.0]).expect("set");
    assert_refused(g.move_j(HOME, OK), "moveJ target");
    assert_eq!(arm.motions().len(), 1);
}

// ---- SafetyConfig ----

fn config(arm: &FakeArm) -> SafetyConfig {
    SafetyConfig {
        workspace: workspace_around(&[home_pose(arm)], 0.2),
        speed: limits(),
        joint_limits: JointLimits::default(),
        max_state_age_s: 0.1,
        path_step_m: 0.01,
        path_step_rad: 0.02,
    }
}

#[test]
fn config_problems_name_each_bad_key() {
    let clock = clock();
    let arm = fake_at(HOME, &clock);
    let mut c = config(&arm);
    c.workspace.min_m[1] = c.workspace.max_m[1] + 1.0;
    c.speed.max_tcp_speed_m_s = -1.0;
    c.max_state_age_s = f64::NAN;
    c.speed.max_blend_m = -0.1;
    c.joint_limits.lower_rad[4] = 10.0;
    let keys: Vec<String> = c
        .problems()
        .into_iter()
        .map(|e| match e {
            ArmError::Config { key, .. } => key,
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(
        keys,
        [
            "workspace.min_m[1]",
            "speed.max_tcp_speed_m_s",
            "max_state_age_s",
            "speed.max_blend_m",
            "joint_limits.lower_rad[4]"
        ]
    );
    assert!(c.wrap(arm, kinematics(), clock).is_err());
}

#[test]
fn config_round_trips_through_json_and_rejects_unknown_keys() {
    let c = SafetyConfig {
        workspace: WorkspaceBox {
            min_m: [-0.9, -0.5, 0.05],
            max_m: [-0.2, 0.5, 0.7],
        },
        speed: limits(),
        joint_limits: JointLimits::default(),
        max_state_age_s: 0.1,
        path_step_m: 0.01,
        path_step_rad: 0.02,
    };
    let text = serde_json::to_string(&c).expect("serialise");
    let back: SafetyConfig = serde_json::from_str(&text).expect("parse");
    assert_eq!(back.problems().len(), 0);
    assert_eq!(back.workspace, c.workspace);
    assert_eq!(back.speed, c.speed);
    let with_typo = text.replacen("\"max_state_age_s\"", "\"max_state_age\"", 1);
    let err = serde_json::from_str::<SafetyConfig>(&with_typo).expect_err("unknown key");
    assert!(err.to_string().contains("max_state_age"), "{err}");
    let nested_typo = text.replacen("\"max_tcp_speed_m_s\"", "\"max_tcp_speed\"", 1);
    assert!(serde_json::from_str::<SafetyConfig>(&nested_typo).is_err());
}

#[tokio::test]
async fn the_full_stack_applies_every_rule() {
    let clock = clock();
    let arm = fake_at(HOME, &clock);
    let c = config(&arm);
    let safe = c.wrap(arm.clone(), kinematics(), clock.clone()).expect("valid");
    let home = home_pose(&arm);
    let mut near = home;
    near[2] -= 0.05;
    safe.move_l(near, OK)
        .expect("allowed")
        .wait()
        .await
        .expect("done");
    let mut fast = OK;
    fast.speed = 1.0;
    assert_refused(safe.move_l(home, fast), "speed");
    let mut outside = home;
    outside[0] += 0.5;
    assert_refused(safe.move_l(outside, OK), "workspace");
    arm.update_state(|s| s.robot_mode = RobotMode::PowerOff);
    assert_refused(safe.move_l(home, OK), "PowerOff");
    assert_eq!(arm.motions().len(), 1);
    assert!(safe.latched().is_none());
}
