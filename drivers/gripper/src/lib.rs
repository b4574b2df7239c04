//! Grippers for pickcell: the [`Gripper`] trait and its backends.
//!
//! A gripper is opened, closed to a width or with a force, and asked whether it holds
//! something. Backends that switch a valve through the robot's digital outputs do it through
//! the small [`DigitalIo`] trait, which the UR arm implements, so this crate needs no robot.

use std::time::Duration;

/// Errors from grippers.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GripperError {
    /// The connection to the gripper (or to the robot whose I/O drives it) is gone.
    #[error("disconnected from {peer}: {reason}")]
    Disconnected {
        /// Address or name of the peer.
        peer: String,
        /// What happened.
        reason: String,
    },
    /// The gripper answered something unexpected.
    #[error("protocol: {0}")]
    Protocol(String),
    /// The gripper did not finish in time.
    #[error("gripper not done after {after:?}")]
    Timeout {
        /// How long we waited.
        after: Duration,
    },
    /// The gripper reports a fault.
    #[error("gripper fault: {0}")]
    Fault(String),
    /// The command is outside what this gripper can do.
    #[error("refused: {0}")]
    Refused(String),
}

/// Setting digital outputs: what a valve-driven gripper needs from the robot.
pub trait DigitalIo: Send + Sync {
    /// Sets a standard digital output of the controller.
    fn set_digital_out(&self, pin: u8, on: bool) -> Result<(), GripperError>;
    /// Sets a tool digital output.
    fn set_tool_digital_out(&self, pin: u8, on: bool) -> Result<(), GripperError>;
    /// Reads a standard digital input (a vacuum switch, say).
    fn digital_in(&self, pin: u8) -> Result<bool, GripperError>;
}
