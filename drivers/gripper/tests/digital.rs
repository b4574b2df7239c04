//! The digital-output gripper against a recording fake `DigitalIo`, on tokio's paused clock:
//! pin levels for active-high and active-low wiring, settle time, the part-present input,
//! vacuum blow-off pulses, refusals, stop, I/O errors, config validation. Also `FakeGripper`.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use pickcell_gripper::digital::{
    DigitalGripper, DigitalGripperConfig, DigitalKind, OutputBank, OutputPin, PresenceInput,
};
use pickcell_gripper::fake::{FakeGripper, GripperCommand};
use pickcell_gripper::{CloseRequest, DigitalIo, Gripper, GripperError};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Write {
    Standard(u8, bool),
    Tool(u8, bool),
}

#[derive(Debug, Default)]
struct FakeIo {
    writes: Mutex<Vec<Write>>,
    inputs: Mutex<u16>,
    fail: Mutex<bool>,
}

impl FakeIo {
    fn writes(&self) -> Vec<Write> {
        self.writes.lock().expect("lock").clone()
    }
    fn set_input(&self, pin: u8, on: bool) {
        let mut bits = self.inputs.lock().expect("lock");
        if on {
            *bits |= 1 << pin;
        } else {
            *bits &= !(1 << pin);
        }
    }
    fn check(&self) -> Result<(), GripperError> {
        if *self.fail.lock().expect("lock") {
            return Err(GripperError::Disconnected {
                peer: "robot".into(),
                reason: "injected".into(),
            });
        }
        Ok(())
    }
}

impl DigitalIo for FakeIo {
    fn set_digital_out(&self, pin: u8, on: bool) -> Result<(), GripperError> {
        self.check()?;
        self.writes.lock().expect("lock").push(Write::Standard(pin, on));
        Ok(())
    }
    fn set_tool_digital_out(&self, pin: u8, on: bool) -> Result<(), GripperError> {
        self.check()?;
        self.writes.lock().expect("lock").push(Write::Tool(pin, on));
        Ok(())
    }
    fn digital_in(&self, pin: u8) -> Result<bool, GripperError> {
        self.check()?;
        Ok(*self.inputs.lock().expect("lock") & (1 << pin) != 0)
    }
}

fn pneumatic() -> DigitalGripperConfig {
    DigitalGripperConfig {
        kind: DigitalKind::Pneumatic,
        grip_output: OutputPin {
            bank: OutputBank::Standard,
            pin: 4,
        },
        release_output: Some(OutputPin {
            bank: OutputBank::Standard,
            pin: 5,
        }),
        active_high: true,
        settle_s: 0.25,
        part_present: Some(PresenceInput {
            pin: 2,
            active_high: true,
        }),
    }
}

#[tokio::test(start_paused = true)]
async fn pneumatic_close_and_open_switch_the_valves_and_wait_to_settle() {
    let io = Arc::new(FakeIo::default());
    let gripper = DigitalGripper::new(Arc::clone(&io), pneumatic()).expect("valid");
    io.set_input(2, true);
    let start = tokio::time::Instant::now();
    let done = gripper
        .close(CloseRequest::full())
        .expect("sent")
        .wait()
        .await
        .expect("closes");
    assert_eq!(
        start.elapsed(),
        Duration::from_millis(250),
        "waits exactly the settle time"
    );
    assert_eq!(done.holding, Some(true));
    assert_eq!(io.writes(), [Write::Standard(5, false), Write::Standard(4, true)]);

    io.set_input(2, false);
    let done = gripper.open().expect("sent").wait().await.expect("opens");
    assert_eq!(done.holding, Some(false));
    assert_eq!(
        &io.writes()[2..],
        [Write::Standard(4, false), Write::Standard(5, true)]
    );
    assert_eq!(gripper.status().expect("status").holding, Some(false));
}

#[tokio::test(start_paused = true)]
async fn active_low_tool_outputs_invert_levels() {
    let io = Arc::new(FakeIo::default());
    let config = DigitalGripperConfig {
        grip_output: OutputPin {
            bank: OutputBank::Tool,
            pin: 0,
        },
        release_output: None,
        active_high: false,
        part_present: Some(PresenceInput {
            pin: 7,
            active_high: false,
        }),
        ..pneumatic()
    };
    let gripper = DigitalGripper::new(Arc::clone(&io), config).expect("valid");
    // Input low means present for an active-low sensor.
    let done = gripper
        .close(CloseRequest::full())
        .expect("sent")
        .wait()
        .await
        .expect("closes");
    assert_eq!(done.holding, Some(true));
    gripper.open().expect("sent").wait().await.expect("opens");
    assert_eq!(io.writes(), [Write::Tool(0, false), Write::Tool(0, true)]);
}

#[tokio::test(start_paused = true)]
async fn vacuum_release_is_a_blow_off_pulse() {
    let io = Arc::new(FakeIo::default());
    let config = DigitalGripperConfig {
        kind: DigitalKind::Vacuum,
        part_present: None,
        ..pneumatic()
    };
    let gripper = DigitalGripper::new(Arc::clone(&io), config).expect("valid");
    let done = gripper
        .close(CloseRequest::full())
        .expect("sent")
        .wait()
        .await
        .expect("suction on");
    assert_eq!(done.holding, None, "no sensor: cannot tell");
    let handle = gripper.open().expect("sent");
    assert_eq!(
        io.writes().last(),
        Some(&Write::Standard(5, true)),
        "blow-off starts at once"
    );
    handle.wait().await.expect("released");
    assert_eq!(
        io.writes().last(),
        Some(&Write::Standard(5, false)),
        "blow-off ends after the settle time"
    );
}

#[tokio::test(start_paused = true)]
async fn widths_and_forces_are_refused_without_switching() {
    let io = Arc::new(FakeIo::default());
    let gripper = DigitalGripper::new(Arc::clone(&io), pneumatic()).expect("valid");
    assert!(!gripper.capabilities().width_control);
    for request in [CloseRequest::to_width(0.02), CloseRequest::with_force(30.0)] {
        assert!(matches!(gripper.close(request), Err(GripperError::Refused(_))));
    }
    assert!(io.writes().is_empty());
}

#[tokio::test(start_paused = true)]
async fn stop_resolves_the_pending_handle_and_a_new_command_supersedes() {
    let io = Arc::new(FakeIo::default());
    let gripper = DigitalGripper::new(Arc::clone(&io), pneumatic()).expect("valid");
    let first = gripper.close(CloseRequest::full()).expect("sent");
    assert!(gripper.status().expect("status").moving);
    let second = gripper.open().expect("sent");
    assert!(matches!(first.wait().await, Err(GripperError::Stopped)));
    gripper.stop().expect("always accepted");
    assert!(matches!(second.wait().await, Err(GripperError::Stopped)));
    assert!(!gripper.status().expect("status").moving);
}

#[tokio::test(start_paused = true)]
async fn io_errors_reach_the_caller() {
    let io = Arc::new(FakeIo::default());
    let gripper = DigitalGripper::new(Arc::clone(&io), pneumatic()).expect("valid");
    *io.fail.lock().expect("lock") = true;
    assert!(matches!(
        gripper.close(CloseRequest::full()),
        Err(GripperError::Disconnected { .. })
    ));
    assert!(matches!(gripper.status(), Err(GripperError::Disconnected { .. })));
}

#[test]
fn config_problems_name_each_key() {
    let config = DigitalGripperConfig {
        grip_output: OutputPin {
            bank: OutputBank::Tool,
            pin: 2,
        },
        release_output: Some(OutputPin {
            bank: OutputBank::Standard,
            pin: 16,
        }),
        settle_s: -1.0,
        part_present: Some(PresenceInput {
            pin: 20,
            active_high: true,
        }),
        ..pneumatic()
    };
    let keys: Vec<String> = config
        .problems()
        .into_iter()
        .map(|e| match e {
            GripperError::Config { key, .. } => key,
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(
        keys,
        [
            "grip_output.pin",
            "release_output.pin",
            "settle_s",
            "part_present.pin"
        ]
    );
    assert!(DigitalGripper::new(Arc::new(FakeIo::default()), config).is_err());
    assert!(pneumatic().problems().is_empty());
}

#[tokio::test(start_paused = true)]
async fn fake_gripper_records_and_injects() {
    let fake = FakeGripper::new();
    fake.close(CloseRequest::to_width(0.04))
        .expect("sent")
        .wait()
        .await
        .expect("closes");
    fake.fail_next(1);
    assert!(matches!(fake.open(), Err(GripperError::Protocol(_))));
    fake.open().expect("sent").wait().await.expect("opens");
    fake.set_delay(Some(Duration::from_millis(300)));
    let start = tokio::time::Instant::now();
    let handle = fake.close(CloseRequest::full()).expect("sent");
    assert!(fake.status().expect("status").moving);
    let done = handle.wait().await.expect("closes");
    assert_eq!(start.elapsed(), Duration::from_millis(300));
    assert_eq!(done.holding, Some(true));
    fake.set_fault(Some("overcurrent".into()));
    assert!(matches!(
        fake.close(CloseRequest::full()).expect("sent").wait().await,
        Err(GripperError::Fault(_))
    ));
    fake.set_disconnected(true);
    assert!(matches!(fake.status(), Err(GripperError::Disconnected { .. })));
    fake.stop().expect("always accepted");
    assert_eq!(
        fake.commands(),
        [
            GripperCommand::Close(CloseRequest::to_width(0.04)),
            GripperCommand::Open,
            GripperCommand::Open,
            GripperCommand::Close(CloseRequest::full()),
            GripperCommand::Close(CloseRequest::full()),
            GripperCommand::Stop,
        ]
    );
}
