//! `RtdeArm` with pickcell's control program against the simulator: each command, the motion
//! handle's outcomes (done, stopped, protective stop, e-stop, program stopped), the watchdog
//! stopping the arm when the client dies, and FK agreeing with the simulator's TCP pose.

mod common;

use std::time::Duration;

use common::{eventually, running_sim};
use pickcell_ur::arm::{Arm, ArmError, MotionParams, RobotMode};
use pickcell_ur::control::{RtdeArm, RtdeArmConfig};
use pickcell_ur::error::UrError;
use pickcell_ur::kinematics::{DhParams, forward, isometry_to_pose_vector, pose_vector_to_isometry};
use pickcell_ur::sim::{Runtime, SimController};

const HOME: [f64; 6] = [0.0, -1.571, 1.571, -1.571, -1.571, 0.0];

fn arm_config(sim: &SimController) -> RtdeArmConfig {
    let a = sim.addresses();
    let mut cfg = RtdeArmConfig::new(a.rtde.ip().to_string());
    cfg.rtde_port = a.rtde.port();
    cfg.script_port = a.secondary.port();
    cfg.motion_timeout = Duration::from_secs(5);
    cfg
}

async fn arm(sim: &SimController) -> RtdeArm {
    RtdeArm::connect(arm_config(sim))
        .await
        .expect("arm connects and the program runs")
}

fn joint_params() -> MotionParams {
    MotionParams {
        speed: 1.0,
        acceleration: 8.0,
        blend_m: 0.0,
    }
}

fn max_abs_diff(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn move_j_arrives_and_the_handle_reports_it() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    let target = [0.2, -1.4, 1.4, -1.6, -1.5, 0.1];
    let done = arm
        .move_j(target, joint_params())
        .expect("accepted")
        .wait_timeout(Duration::from_secs(3))
        .await
        .expect("done");
    assert!(
        max_abs_diff(&done.final_q, &target) < 1e-9,
        "final {:?}",
        done.final_q
    );
    assert!(max_abs_diff(&sim.state().q, &target) < 1e-9);
    let state = arm.state().expect("state");
    assert_eq!(state.robot_mode, RobotMode::Running);
    assert_eq!(state.runtime_state, 2);
    assert!(max_abs_diff(&state.actual_q, &target) < 1e-9);
    // The pose reported by the controller is FK of the reported joints, same DH model.
    let fk = isometry_to_pose_vector(&forward(&DhParams::UR5E, &state.actual_q));
    assert!(
        max_abs_diff(&fk, &state.actual_tcp_pose) < 1e-9,
        "FK {fk:?} vs sim {:?}",
        state.actual_tcp_pose
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn move_j_respects_the_speed_limit() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    let params = MotionParams {
        speed: 0.5,
        acceleration: 2.0,
        blend_m: 0.0,
    };
    let handle = arm
        .move_j([0.3, -1.571, 1.571, -1.571, -1.571, 0.0], params)
        .expect("accepted");
    let mut peak: f64 = 0.0;
    let mut samples = 0;
    let watch = async {
        loop {
            let s = sim.state();
            peak = peak.max(s.qd[0].abs());
            samples += 1;
            tokio::time::sleep(Duration::from_millis(3)).await;
        }
    };
    tokio::select! {
        r = handle.wait_timeout(Duration::from_secs(3)) => { r.expect("done"); }
        _ = watch => {}
    }
    assert!(samples > 20);
    assert!(
        peak <= 0.5 + 1e-9 && peak > 0.4,
        "peak joint speed {peak} rad/s with a 0.5 limit"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn move_l_goes_straight_to_the_pose() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    let start = arm.state().expect("state").actual_tcp_pose;
    let mut target = start;
    target[0] += 0.05;
    target[2] -= 0.04;
    let params = MotionParams {
        speed: 0.25,
        acceleration: 2.0,
        blend_m: 0.0,
    };
    let handle = arm.move_l(target, params).expect("accepted");
    let mut max_off_line: f64 = 0.0;
    let line = nalgebra::Vector3::new(target[0] - start[0], target[1] - start[1], target[2] - start[2]);
    let check = async {
        loop {
            let p = sim.state().tcp_pose();
            let v = nalgebra::Vector3::new(p[0] - start[0], p[1] - start[1], p[2] - start[2]);
            let off = (v - line * (v.dot(&line) / line.norm_squared())).norm();
            max_off_line = max_off_line.max(off);
            tokio::time::sleep(Duration::from_millis(3)).await;
        }
    };
    let done = tokio::select! {
        r = handle.wait_timeout(Duration::from_secs(3)) => r.expect("done"),
        _ = check => unreachable!(),
    };
    let reached = pose_vector_to_isometry(&done.final_tcp_pose);
    let wanted = pose_vector_to_isometry(&target);
    assert!((reached.translation.vector - wanted.translation.vector).norm() < 1e-6);
    assert!(reached.rotation.angle_to(&wanted.rotation) < 1e-6);
    assert!(max_off_line < 1e-6, "left the straight line by {max_off_line} m");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stop_halts_a_motion_short_of_its_target() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    let target = [1.5, -1.571, 1.571, -1.571, -1.571, 0.0];
    let handle = arm
        .move_j(
            target,
            MotionParams {
                speed: 0.5,
                acceleration: 2.0,
                blend_m: 0.0,
            },
        )
        .expect("accepted");
    assert!(
        eventually(Duration::from_secs(2), || sim.state().q[0] > 0.1).await,
        "moving"
    );
    arm.stop(4.0).expect("stop is always accepted");
    match handle.wait_timeout(Duration::from_secs(2)).await {
        Err(ArmError::Stopped) => {}
        other => panic!("expected Stopped, got {other:?}"),
    }
    assert!(
        eventually(Duration::from_secs(1), || sim
            .state()
            .qd
            .iter()
            .all(|v| *v == 0.0))
        .await,
        "at rest"
    );
    let q0 = sim.state().q[0];
    assert!(q0 < 1.0, "stopped short of the target, at {q0}");
    // The program still runs: the next motion works.
    let back = arm
        .move_j(HOME, joint_params())
        .expect("accepted")
        .wait_timeout(Duration::from_secs(4))
        .await;
    assert!(back.is_ok(), "{back:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_new_motion_supersedes_the_running_one() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    let first = arm
        .move_j([1.0, -1.571, 1.571, -1.571, -1.571, 0.0], joint_params())
        .expect("accepted");
    assert!(eventually(Duration::from_secs(2), || sim.state().q[0] > 0.05).await);
    let second_target = [-0.1, -1.571, 1.571, -1.571, -1.571, 0.0];
    let second = arm.move_j(second_target, joint_params()).expect("accepted");
    assert!(matches!(
        first.wait_timeout(Duration::from_secs(3)).await,
        Err(ArmError::Stopped)
    ));
    let done = second
        .wait_timeout(Duration::from_secs(4))
        .await
        .expect("second done");
    assert!(max_abs_diff(&done.final_q, &second_target) < 1e-9);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn outputs_tcp_and_payload_reach_the_controller() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    arm.set_digital_out(3, true).expect("do");
    arm.set_digital_out(9, true).expect("configurable do");
    arm.set_tool_digital_out(1, true).expect("tool do");
    arm.set_tcp([0.0, 0.0, 0.15, 0.0, 0.0, 0.0]).expect("tcp");
    arm.set_payload(1.2, [0.0, 0.0, 0.05]).expect("payload");
    assert!(
        eventually(Duration::from_secs(2), || {
            let s = sim.state();
            s.standard_do == 1 << 3 && s.configurable_do == 1 << 1 && s.tool_do == 0b10 && s.payload_kg == 1.2
        })
        .await,
        "all five commands applied in order"
    );
    assert_eq!(sim.state().tcp_offset, [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]);
    assert!(
        eventually(Duration::from_secs(1), || arm
            .state()
            .is_ok_and(|s| s.digital_output_bits == (1 << 3) | (1 << 9) | (1 << 17)))
        .await
    );
    arm.set_digital_out(3, false).expect("do off");
    assert!(eventually(Duration::from_secs(1), || sim.state().standard_do == 0).await);
    // The TCP pose now includes the offset: 15 cm along the flange z axis.
    let s = arm.state().expect("state");
    let flange = forward(&DhParams::UR5E, &s.actual_q);
    let tcp = flange * pose_vector_to_isometry(&[0.0, 0.0, 0.15, 0.0, 0.0, 0.0]);
    assert!(max_abs_diff(&isometry_to_pose_vector(&tcp), &s.actual_tcp_pose) < 1e-9);
    assert!(matches!(
        arm.set_digital_out(16, true),
        Err(ArmError::Refused { .. })
    ));
    assert!(matches!(
        arm.set_tool_digital_out(2, true),
        Err(ArmError::Refused { .. })
    ));
    assert!(matches!(
        arm.set_payload(f64::NAN, [0.0; 3]),
        Err(ArmError::Refused { .. })
    ));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn protective_stop_fails_the_motion_and_refuses_the_next() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    let handle = arm
        .move_j([1.0, -1.571, 1.571, -1.571, -1.571, 0.0], joint_params())
        .expect("accepted");
    assert!(eventually(Duration::from_secs(2), || sim.state().q[0] > 0.05).await);
    sim.protective_stop();
    assert!(matches!(
        handle.wait_timeout(Duration::from_secs(2)).await,
        Err(ArmError::ProtectiveStop)
    ));
    let q = sim.state().q;
    assert!(
        eventually(Duration::from_millis(300), || arm
            .state()
            .is_ok_and(|s| s.safety_status_bits & 4 != 0))
        .await
    );
    assert!(matches!(
        arm.move_j(HOME, joint_params()),
        Err(ArmError::ProtectiveStop)
    ));
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert_eq!(sim.state().q, q, "nothing moved");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn entering_the_stop_region_is_a_protective_stop() {
    let mut cfg = pickcell_ur::sim::SimConfig::default().running();
    // Home puts the UR5e TCP near x = -0.49; a box from -0.46 on in x catches a move towards +x.
    let home_tcp = isometry_to_pose_vector(&forward(&DhParams::UR5E, &HOME));
    cfg.stop_region = Some(pickcell_ur::sim::Region {
        min_m: [home_tcp[0] + 0.02, -5.0, -5.0],
        max_m: [5.0, 5.0, 5.0],
    });
    let sim = common::sim_with(cfg).await;
    let arm = arm(&sim).await;
    let mut target = home_tcp;
    target[0] += 0.1;
    let handle = arm
        .move_l(
            target,
            MotionParams {
                speed: 0.2,
                acceleration: 2.0,
                blend_m: 0.0,
            },
        )
        .expect("accepted");
    assert!(matches!(
        handle.wait_timeout(Duration::from_secs(3)).await,
        Err(ArmError::ProtectiveStop)
    ));
    let x = sim.state().tcp_pose()[0];
    assert!(
        x >= home_tcp[0] + 0.02 && x < home_tcp[0] + 0.03,
        "stopped on entering, at x {x}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn emergency_stop_fails_the_motion() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    let handle = arm
        .move_j([1.0, -1.571, 1.571, -1.571, -1.571, 0.0], joint_params())
        .expect("accepted");
    assert!(eventually(Duration::from_secs(2), || sim.state().q[0] > 0.05).await);
    sim.emergency_stop();
    assert!(matches!(
        handle.wait_timeout(Duration::from_secs(2)).await,
        Err(ArmError::EmergencyStop)
    ));
    assert!(
        eventually(Duration::from_millis(300), || arm
            .state()
            .is_ok_and(|s| s.robot_mode == RobotMode::PowerOff))
        .await
    );
    assert!(matches!(
        arm.move_j(HOME, joint_params()),
        Err(ArmError::EmergencyStop)
    ));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn program_stopped_from_the_dashboard_fails_the_motion_until_restarted() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    let handle = arm
        .move_j([1.0, -1.571, 1.571, -1.571, -1.571, 0.0], joint_params())
        .expect("accepted");
    assert!(eventually(Duration::from_secs(2), || sim.state().q[0] > 0.05).await);
    let mut d = pickcell_ur::dashboard::DashboardClient::connect(
        &sim.addresses().dashboard.to_string(),
        Duration::from_secs(2),
    )
    .await
    .expect("dashboard");
    d.stop().await.expect("stop");
    assert!(matches!(
        handle.wait_timeout(Duration::from_secs(2)).await,
        Err(ArmError::ProgramStopped)
    ));
    assert!(
        eventually(Duration::from_millis(300), || matches!(
            arm.move_j(HOME, joint_params()),
            Err(ArmError::ProgramStopped)
        ))
        .await
    );
    arm.start_program().await.expect("restarts");
    let back = arm
        .move_j(HOME, joint_params())
        .expect("accepted")
        .wait_timeout(Duration::from_secs(4))
        .await;
    assert!(back.is_ok(), "{back:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watchdog_stops_the_arm_when_the_client_dies() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    let handle = arm
        .move_j(
            [1.5, -1.571, 1.571, -1.571, -1.571, 0.0],
            MotionParams {
                speed: 0.5,
                acceleration: 2.0,
                blend_m: 0.0,
            },
        )
        .expect("accepted");
    assert!(eventually(Duration::from_secs(2), || sim.state().q[0] > 0.1).await);
    drop(handle);
    drop(arm); // the daemon dies: no more heartbeat
    let died_at = std::time::Instant::now();
    assert!(
        eventually(Duration::from_secs(2), || sim.state().runtime == Runtime::Stopped).await,
        "program halted"
    );
    assert!(
        eventually(Duration::from_secs(2), || sim.state().motion.is_none()).await,
        "arm at rest"
    );
    let q0 = sim.state().q[0];
    // 0.5 s of watchdog at 0.5 rad/s, then 3 rad/s² of braking: well short of 1.5.
    assert!(q0 < 1.0, "stopped at {q0}");
    assert!(died_at.elapsed() < Duration::from_secs(2));
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(sim.state().q[0], q0, "and stays still");
    assert!(
        sim.log().iter().any(|l| l.contains("heartbeat lost")),
        "{:?}",
        sim.log()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connect_refuses_a_powered_off_robot_and_local_mode_blocks_the_program() {
    let sim = common::sim_with(pickcell_ur::sim::SimConfig::default()).await;
    match RtdeArm::connect(arm_config(&sim)).await {
        Err(UrError::Refused { what, .. }) => assert!(what.contains("PowerOff"), "{what}"),
        other => panic!("{other:?}"),
    }
    let sim = running_sim().await;
    sim.set_remote_control(false);
    let mut cfg = arm_config(&sim);
    cfg.program_start_timeout = Duration::from_millis(300);
    match RtdeArm::connect(cfg).await {
        Err(UrError::Timeout { waiting_for, .. }) => {
            assert!(waiting_for.contains("control program"), "{waiting_for}")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(sim.state().runtime, Runtime::Stopped);
    assert!(sim.log().iter().any(|l| l.starts_with("C210")), "{:?}", sim.log());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_motion_arguments_are_refused_without_motion() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    let q = sim.state().q;
    assert!(matches!(
        arm.move_j([f64::NAN; 6], joint_params()),
        Err(ArmError::Refused { .. })
    ));
    assert!(matches!(
        arm.move_j(
            HOME,
            MotionParams {
                speed: 0.0,
                acceleration: 1.0,
                blend_m: 0.0
            }
        ),
        Err(ArmError::Refused { .. })
    ));
    assert!(matches!(
        arm.move_l(
            [0.0; 6],
            MotionParams {
                speed: 1.0,
                acceleration: -1.0,
                blend_m: 0.0
            }
        ),
        Err(ArmError::Refused { .. })
    ));
    // An unreachable pose: the controller's IK of the target fails, a runtime exception ends
    // the program, nothing moves.
    let handle = arm
        .move_l(
            [3.0, 0.0, 0.0, 0.0, std::f64::consts::PI, 0.0],
            MotionParams {
                speed: 0.2,
                acceleration: 1.0,
                blend_m: 0.0,
            },
        )
        .expect("sent");
    let outcome = handle.wait_timeout(Duration::from_secs(3)).await;
    assert!(matches!(outcome, Err(ArmError::ProgramStopped)), "{outcome:?}");
    assert_eq!(sim.state().q, q, "nothing moved");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stop_after_a_linear_move_is_a_stopl() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    let start = arm.state().expect("state").actual_tcp_pose;
    let mut target = start;
    target[2] -= 0.3;
    let handle = arm
        .move_l(
            target,
            MotionParams {
                speed: 0.1,
                acceleration: 1.0,
                blend_m: 0.0,
            },
        )
        .expect("accepted");
    assert!(
        eventually(Duration::from_secs(2), || sim.state().tcp_pose()[2]
            < start[2] - 0.02)
        .await,
        "moving down"
    );
    arm.stop(1.0).expect("stop");
    assert!(matches!(
        handle.wait_timeout(Duration::from_secs(2)).await,
        Err(ArmError::Stopped)
    ));
    assert!(
        eventually(Duration::from_secs(1), || sim.state().motion.is_none()).await,
        "at rest"
    );
    let z = sim.state().tcp_pose()[2];
    // 0.1 m/s braked at 1 m/s² travels 5 mm more: well short of the 0.3 m target.
    assert!(z > target[2] + 0.1, "stopped at z {z}, target {}", target[2]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_stream_makes_state_and_motions_errors() {
    let sim = running_sim().await;
    let arm = arm(&sim).await;
    assert!(arm.state().is_ok());
    sim.stall_stream(Duration::from_millis(800));
    assert!(
        eventually(Duration::from_millis(600), || matches!(
            arm.state(),
            Err(ArmError::Stale { .. } | ArmError::Disconnected { .. })
        ))
        .await,
        "{:?}",
        arm.state()
    );
    let q = sim.state().q;
    assert!(
        arm.move_j([0.3, -1.571, 1.571, -1.571, -1.571, 0.0], joint_params())
            .is_err(),
        "refused while stale"
    );
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert_eq!(sim.state().q, q, "nothing moved");
    // The stream comes back (the watchdog may have stopped the program meanwhile: restart it).
    assert!(
        eventually(Duration::from_secs(3), || arm.state().is_ok()).await,
        "state again"
    );
    if sim.state().runtime != Runtime::Playing {
        arm.start_program().await.expect("restart");
    }
    let done = arm
        .move_j(HOME, joint_params())
        .expect("accepted")
        .wait_timeout(Duration::from_secs(3))
        .await;
    assert!(done.is_ok(), "{done:?}");
}
