//! `ArmDigitalIo` over `FakeArm`: outputs reach the arm, inputs come from the state bits, a
//! latched safety guard holds the valves too; and the digital gripper driven through it.

use std::sync::Arc;
use std::time::Duration;

use pickcell_gripper::digital::{
    DigitalGripper, DigitalGripperConfig, DigitalKind, OutputBank, OutputPin, PresenceInput,
};
use pickcell_gripper::{CloseRequest, DigitalIo, Gripper, GripperError};
use pickcell_ur::arm::{Arm, SafetyMode};
use pickcell_ur::fake::{ArmCommand, FakeArm};
use pickcell_ur::io::ArmDigitalIo;
use pickcell_ur::safety::{Clock, ManualClock, StateGuard};

#[test]
fn outputs_reach_the_arm_and_inputs_come_from_the_state() {
    let arm = Arc::new(FakeArm::new());
    let io = ArmDigitalIo::new(Arc::clone(&arm));
    io.set_digital_out(5, true).expect("set");
    io.set_tool_digital_out(0, true).expect("set");
    assert_eq!(
        arm.commands(),
        [
            ArmCommand::SetDigitalOut { pin: 5, on: true },
            ArmCommand::SetToolDigitalOut { pin: 0, on: true }
        ]
    );
    arm.update_state(|s| s.digital_input_bits = (1 << 3) | (1 << 16));
    assert!(io.digital_in(3).expect("read"));
    assert!(!io.digital_in(4).expect("read"));
    assert!(io.digital_in(16).expect("tool input 0"));
    assert!(matches!(io.digital_in(18), Err(GripperError::Refused(_))));
    assert!(matches!(
        io.set_digital_out(16, true),
        Err(GripperError::Refused(_))
    ));
    assert!(matches!(
        io.set_tool_digital_out(2, true),
        Err(GripperError::Refused(_))
    ));
    assert_eq!(arm.commands().len(), 2, "refused pins never reach the arm");
    arm.set_disconnected(true);
    assert!(matches!(io.digital_in(3), Err(GripperError::Disconnected { .. })));
}

#[test]
fn a_latched_guard_holds_the_valves() {
    let clock = Arc::new(ManualClock::new(Duration::from_secs(1)));
    let fake = FakeArm::new().with_clock(clock.clone());
    let dyn_clock: Arc<dyn Clock> = clock;
    let guard = Arc::new(StateGuard::new(fake, dyn_clock, Duration::from_millis(100)));
    guard
        .inner()
        .update_state(|s| s.safety_mode = SafetyMode::ProtectiveStop);
    let _ = guard.state().expect("state");
    let io = ArmDigitalIo::new(Arc::clone(&guard));
    assert!(matches!(
        io.set_digital_out(4, true),
        Err(GripperError::Refused(_))
    ));
    assert!(guard.inner().commands().is_empty());
}

#[tokio::test(start_paused = true)]
async fn a_pneumatic_gripper_through_the_arm() {
    let arm = Arc::new(FakeArm::new());
    let io = Arc::new(ArmDigitalIo::new(Arc::clone(&arm)));
    let config = DigitalGripperConfig {
        kind: DigitalKind::Pneumatic,
        grip_output: OutputPin {
            bank: OutputBank::Tool,
            pin: 0,
        },
        release_output: Some(OutputPin {
            bank: OutputBank::Tool,
            pin: 1,
        }),
        active_high: true,
        settle_s: 0.2,
        part_present: Some(PresenceInput {
            pin: 2,
            active_high: true,
        }),
    };
    let gripper = DigitalGripper::new(io, config).expect("valid");
    arm.update_state(|s| s.digital_input_bits = 1 << 2);
    let done = gripper
        .close(CloseRequest::full())
        .expect("sent")
        .wait()
        .await
        .expect("closed");
    assert_eq!(done.holding, Some(true));
    assert_eq!(
        arm.state().expect("state").digital_output_bits,
        1 << 16,
        "tool output 0 on, 1 off"
    );
    gripper.open().expect("sent").wait().await.expect("opened");
    assert_eq!(arm.state().expect("state").digital_output_bits, 1 << 17);
}
