//! `FakeArm`: recording, state updates after motions (with FK/IK), delays on the paused clock,
//! and every injected fault.

use std::sync::Arc;
use std::time::Duration;

use pickcell_ur::arm::{Arm, ArmError, MotionParams, SafetyMode};
use pickcell_ur::fake::{
    ArmCommand, FakeArm, MotionFault, SAFETY_BIT_EMERGENCY_STOP, SAFETY_BIT_PROTECTIVE_STOP,
};
use pickcell_ur::kinematics::{DhParams, UrKinematics, isometry_to_pose_vector, pose_vector_to_isometry};
use pickcell_ur::safety::ManualClock;

const HOME: [f64; 6] = [0.0, -1.2, 1.4, -1.77, -1.57, 0.0];
const SLOW: MotionParams = MotionParams {
    speed: 0.5,
    acceleration: 1.0,
    blend_m: 0.0,
};

fn kinematics() -> UrKinematics {
    UrKinematics::new(DhParams::UR5E).expect("UR5e")
}

fn arm_at_home() -> FakeArm {
    let arm = FakeArm::new();
    arm.update_state(|s| s.actual_q = HOME);
    // Sets the TCP pose of HOME too.
    arm.with_kinematics(kinematics())
}

#[tokio::test]
async fn records_every_command_in_order() {
    let arm = FakeArm::new();
    arm.move_j([0.1; 6], SLOW)
        .expect("sent")
        .wait()
        .await
        .expect("done");
    arm.move_l([0.4, 0.1, 0.3, 0.0, 3.0, 0.0], SLOW)
        .expect("sent")
        .wait()
        .await
        .expect("done");
    arm.set_digital_out(3, true).expect("set");
    arm.set_tool_digital_out(1, true).expect("set");
    arm.set_tcp([0.0, 0.0, 0.15, 0.0, 0.0, 0.0]).expect("set");
    arm.set_payload(0.8, [0.0, 0.0, 0.05]).expect("set");
    arm.stop(2.0).expect("stop");
    assert_eq!(
        arm.commands(),
        [
            ArmCommand::MoveJ {
                target_q: [0.1; 6],
                params: SLOW
            },
            ArmCommand::MoveL {
                target_pose: [0.4, 0.1, 0.3, 0.0, 3.0, 0.0],
                params: SLOW
            },
            ArmCommand::SetDigitalOut { pin: 3, on: true },
            ArmCommand::SetToolDigitalOut { pin: 1, on: true },
            ArmCommand::SetTcp {
                tcp_from_flange: [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]
            },
            ArmCommand::SetPayload {
                mass_kg: 0.8,
                cog_m: [0.0, 0.0, 0.05]
            },
            ArmCommand::Stop { deceleration: 2.0 },
        ]
    );
    assert_eq!(arm.motions().len(), 2);
    let bits = arm.state().expect("state").digital_output_bits;
    assert_eq!(bits, (1 << 3) | (1 << 17));
}

#[tokio::test]
async fn motions_move_the_state_consistently_with_the_kinematics() {
    let arm = arm_at_home();
    let kin = kinematics();
    let target_q = [0.3, -1.0, 1.2, -1.6, -1.5, 0.4];
    let done = arm
        .move_j(target_q, SLOW)
        .expect("sent")
        .wait()
        .await
        .expect("done");
    let state = arm.state().expect("state");
    assert_eq!(state.actual_q, target_q);
    assert_eq!(done.final_q, target_q);
    let expected_pose = isometry_to_pose_vector(&kin.forward_tcp(&target_q));
    assert_eq!(state.actual_tcp_pose, expected_pose);

    // moveL: the joints are solved near the current ones and reach the pose.
    let mut target_pose = state.actual_tcp_pose;
    target_pose[2] -= 0.05;
    arm.move_l(target_pose, SLOW)
        .expect("sent")
        .wait()
        .await
        .expect("done");
    let state = arm.state().expect("state");
    let reached = kin.forward_tcp(&state.actual_q);
    assert!(
        (reached.translation.vector - pose_vector_to_isometry(&target_pose).translation.vector).norm() < 1e-9
    );
    assert!(
        (0..6).all(|j| (state.actual_q[j] - target_q[j]).abs() < 0.3),
        "stayed on the same branch"
    );
}

#[tokio::test(start_paused = true)]
async fn delayed_motions_finish_after_the_delay() {
    let arm = FakeArm::new();
    arm.set_motion_delay(Some(Duration::from_millis(800)));
    let start = tokio::time::Instant::now();
    let handle = arm.move_j([0.5; 6], SLOW).expect("sent");
    tokio::time::sleep(Duration::from_millis(400)).await;
    assert_eq!(arm.state().expect("state").actual_q, [0.0; 6], "not there yet");
    handle.wait().await.expect("done");
    assert_eq!(start.elapsed(), Duration::from_millis(800));
    assert_eq!(arm.state().expect("state").actual_q, [0.5; 6]);
}

#[tokio::test(start_paused = true)]
async fn stop_and_a_newer_motion_end_the_pending_one() {
    let arm = FakeArm::new();
    arm.set_motion_delay(Some(Duration::from_secs(1)));
    let first = arm.move_j([0.5; 6], SLOW).expect("sent");
    let second = arm.move_j([0.6; 6], SLOW).expect("sent");
    assert!(matches!(first.wait().await, Err(ArmError::Stopped)));
    arm.stop(3.0).expect("stop");
    assert!(matches!(second.wait().await, Err(ArmError::Stopped)));
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(
        arm.state().expect("state").actual_q,
        [0.0; 6],
        "a stopped motion never arrives"
    );
}

#[tokio::test]
async fn fail_next_and_disconnect() {
    let arm = FakeArm::new();
    arm.fail_next(2);
    assert!(matches!(arm.move_j([0.1; 6], SLOW), Err(ArmError::Protocol(_))));
    assert!(matches!(arm.set_digital_out(0, true), Err(ArmError::Protocol(_))));
    arm.set_digital_out(0, true).expect("third call works");
    arm.set_disconnected(true);
    assert!(matches!(arm.state(), Err(ArmError::Disconnected { .. })));
    assert!(matches!(arm.stop(1.0), Err(ArmError::Disconnected { .. })));
    arm.set_disconnected(false);
    arm.state().expect("back");
}

#[tokio::test(start_paused = true)]
async fn disconnect_during_a_motion_resolves_its_handle() {
    let arm = FakeArm::new();
    arm.set_motion_delay(Some(Duration::from_secs(1)));
    let handle = arm.move_j([0.5; 6], SLOW).expect("sent");
    arm.set_disconnected(true);
    assert!(matches!(handle.wait().await, Err(ArmError::Disconnected { .. })));
}

#[tokio::test(start_paused = true)]
async fn stops_during_a_motion_change_the_state_and_fail_the_handle() {
    for (fault, expected_mode) in [
        (MotionFault::ProtectiveStop, SafetyMode::ProtectiveStop),
        (MotionFault::EmergencyStop, SafetyMode::RobotEmergencyStop),
    ] {
        let arm = FakeArm::new();
        arm.inject_motion_fault(fault, Duration::from_millis(300));
        let start = tokio::time::Instant::now();
        let outcome = arm.move_j([0.5; 6], SLOW).expect("sent").wait().await;
        assert_eq!(start.elapsed(), Duration::from_millis(300));
        let state = arm.state().expect("state");
        assert_eq!(state.safety_mode, expected_mode);
        assert_eq!(state.actual_q, [0.0; 6], "the motion did not arrive");
        match (fault, outcome) {
            (MotionFault::ProtectiveStop, Err(ArmError::ProtectiveStop)) => {
                assert_ne!(state.safety_status_bits & SAFETY_BIT_PROTECTIVE_STOP, 0);
            }
            (MotionFault::EmergencyStop, Err(ArmError::EmergencyStop)) => {
                assert_ne!(state.safety_status_bits & SAFETY_BIT_EMERGENCY_STOP, 0);
            }
            (fault, outcome) => panic!("{fault:?}: got {outcome:?}"),
        }
        // Only the next motion: a later one completes.
        arm.move_j([0.2; 6], SLOW)
            .expect("sent")
            .wait()
            .await
            .expect("done");
    }
    let arm = FakeArm::new();
    arm.inject_motion_fault(MotionFault::ProgramStopped, Duration::ZERO);
    assert!(matches!(
        arm.move_j([0.5; 6], SLOW).expect("sent").wait().await,
        Err(ArmError::ProgramStopped)
    ));
    assert_eq!(arm.state().expect("state").runtime_state, 1);
}

#[tokio::test]
async fn stale_state_stops_advancing() {
    let clock = Arc::new(ManualClock::new(Duration::from_secs(10)));
    let arm = FakeArm::new().with_clock(clock.clone());
    assert_eq!(arm.state().expect("state").received_at, Duration::from_secs(10));
    clock.advance(Duration::from_secs(1));
    assert_eq!(arm.state().expect("state").received_at, Duration::from_secs(11));
    arm.set_stale(true);
    clock.advance(Duration::from_secs(5));
    assert_eq!(arm.state().expect("state").received_at, Duration::from_secs(11));
    arm.move_j([0.4; 6], SLOW)
        .expect("sent")
        .wait()
        .await
        .expect("done");
    assert_eq!(
        arm.state().expect("state").actual_q,
        [0.0; 6],
        "a stale state does not show motions"
    );
    arm.set_stale(false);
    assert_eq!(arm.state().expect("state").received_at, Duration::from_secs(16));
}

#[tokio::test]
async fn bad_pins_are_refused() {
    let arm = FakeArm::new();
    assert!(matches!(
        arm.set_digital_out(16, true),
        Err(ArmError::Refused { .. })
    ));
    assert!(matches!(
        arm.set_tool_digital_out(2, true),
        Err(ArmError::Refused { .. })
    ));
}
