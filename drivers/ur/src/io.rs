//! The robot's digital I/O as a gripper's [`DigitalIo`]: [`ArmDigitalIo`] sets outputs through
//! any [`Arm`] (a safety-wrapped one included, so a latched stop also holds the valves) and
//! reads inputs from the newest robot state's `actual_digital_input_bits`.

use std::sync::Arc;

use pickcell_gripper::{DigitalIo, GripperError};

use crate::arm::{Arm, ArmError};

/// [`DigitalIo`] over an [`Arm`].
#[derive(Debug)]
pub struct ArmDigitalIo<A: ?Sized> {
    arm: Arc<A>,
}

impl<A: Arm + ?Sized> ArmDigitalIo<A> {
    /// Digital I/O of `arm`.
    pub fn new(arm: Arc<A>) -> Self {
        Self { arm }
    }

    /// The arm.
    pub fn arm(&self) -> &Arc<A> {
        &self.arm
    }
}

/// An arm's error in the gripper's terms: a lost connection stays one, a refusal stays one,
/// anything else is a protocol error carrying the text.
pub fn gripper_error(e: ArmError) -> GripperError {
    match e {
        ArmError::Disconnected { peer, reason } => GripperError::Disconnected { peer, reason },
        ArmError::Refused { reason } => GripperError::Refused(reason),
        ArmError::Timeout { after } => GripperError::Timeout { after },
        other => GripperError::Protocol(format!("robot I/O: {other}")),
    }
}

impl<A: Arm + ?Sized> DigitalIo for ArmDigitalIo<A> {
    fn set_digital_out(&self, pin: u8, on: bool) -> Result<(), GripperError> {
        if pin > 15 {
            return Err(GripperError::Refused(format!(
                "digital output {pin} does not exist (0-15)"
            )));
        }
        self.arm.set_digital_out(pin, on).map_err(gripper_error)
    }

    fn set_tool_digital_out(&self, pin: u8, on: bool) -> Result<(), GripperError> {
        if pin > 1 {
            return Err(GripperError::Refused(format!(
                "tool digital output {pin} does not exist (0-1)"
            )));
        }
        self.arm.set_tool_digital_out(pin, on).map_err(gripper_error)
    }

    fn digital_in(&self, pin: u8) -> Result<bool, GripperError> {
        // Bits 0-7 standard, 8-15 configurable, 16-17 tool inputs.
        if pin > 17 {
            return Err(GripperError::Refused(format!(
                "digital input {pin} does not exist (0-17)"
            )));
        }
        let state = self.arm.state().map_err(gripper_error)?;
        Ok(state.digital_input_bits & (1 << pin) != 0)
    }
}
