//! Grippers for pickcell: the [`Gripper`] trait and its backends.
//!
//! A gripper is opened, closed to a width or with a force, and asked whether it holds
//! something. Backends that switch a valve through the robot's digital outputs do it through
//! the small [`DigitalIo`] trait, which the UR arm implements, so this crate needs no robot.
//!
//! - [`digital`]: pneumatic or vacuum grippers on digital outputs (seed 2's pneumatic gripper).
//! - [`robotiq`]: Robotiq 2F-85/2F-140 over the URCap's text socket (port 63352), and
//!   [`robotiq::emulator`], a server speaking the same protocol for tests and the simulator.
//! - [`fake`]: [`FakeGripper`](fake::FakeGripper), which records commands and injects faults.
//!
//! Like the arm, starting a gripper motion and waiting for it are two things: [`Gripper::open`]
//! and [`Gripper::close`] return a [`GripHandle`] at once; awaiting it gives how the motion
//! ended. Dropping the handle does not stop the gripper; call [`Gripper::stop`].

use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::sync::oneshot;

pub mod digital;
pub mod fake;
pub mod robotiq;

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
    /// A configuration value is invalid.
    #[error("gripper config `{key}`: {reason}")]
    Config {
        /// The key, as written in the config file.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The motion was stopped by [`Gripper::stop`] (or superseded by a newer command).
    #[error("gripper motion stopped")]
    Stopped,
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

/// How to close: to a width, with a force, or both. The default closes fully with the
/// backend's configured force.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CloseRequest {
    /// Target opening between the fingers, metres; `None`: close fully (until an object).
    pub width_m: Option<f64>,
    /// Grip force, newtons; `None`: the backend's default.
    pub force_n: Option<f64>,
}

impl CloseRequest {
    /// Close fully with the default force.
    pub fn full() -> Self {
        Self::default()
    }

    /// Close to a width (metres), default force.
    pub fn to_width(width_m: f64) -> Self {
        Self {
            width_m: Some(width_m),
            force_n: None,
        }
    }

    /// Close fully with a force (newtons).
    pub fn with_force(force_n: f64) -> Self {
        Self {
            width_m: None,
            force_n: Some(force_n),
        }
    }
}

/// What a backend can do, so callers know which [`CloseRequest`] fields it honours.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Capabilities {
    /// Closes to a requested width.
    pub width_control: bool,
    /// Closes with a requested force.
    pub force_control: bool,
    /// Largest opening, metres (`None`: not known, e.g. a suction cup).
    pub stroke_m: Option<f64>,
    /// Reports whether it holds something (a sensor, or object detection).
    pub senses_object: bool,
}

/// The gripper's state, as last known.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GripperStatus {
    /// Ready to take commands (activated, connected).
    pub ready: bool,
    /// Fingers moving now.
    pub moving: bool,
    /// Opening between the fingers, metres, when the gripper measures it.
    pub width_m: Option<f64>,
    /// Holding an object: `Some(true)` when detected, `Some(false)` when known empty, `None`
    /// when the gripper cannot tell.
    pub holding: Option<bool>,
    /// A fault the gripper reports, with its code or text.
    pub fault: Option<String>,
}

/// How a gripper motion ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GripDone {
    /// Opening at the end, metres, when measured.
    pub width_m: Option<f64>,
    /// Whether an object stopped the fingers / is sensed (`None`: cannot tell).
    pub holding: Option<bool>,
}

/// The handle a gripper motion returns. Await [`GripHandle::wait`] for the outcome.
///
/// Dropping it does not stop the gripper; use [`Gripper::stop`].
#[must_use = "a grip handle must be awaited to learn whether the gripper finished"]
#[derive(Debug)]
pub struct GripHandle {
    outcome: oneshot::Receiver<Result<GripDone, GripperError>>,
}

/// The sending side of a [`GripHandle`], held by whoever watches the motion.
#[derive(Debug)]
pub struct GripCompleter {
    tx: oneshot::Sender<Result<GripDone, GripperError>>,
}

impl GripHandle {
    /// A pending handle and the completer that resolves it.
    pub fn pending() -> (Self, GripCompleter) {
        let (tx, rx) = oneshot::channel();
        (Self { outcome: rx }, GripCompleter { tx })
    }

    /// A handle that is already resolved.
    pub fn ready(outcome: Result<GripDone, GripperError>) -> Self {
        let (handle, completer) = Self::pending();
        completer.complete(outcome);
        handle
    }

    /// Waits for the outcome. A completer dropped without an answer reads as
    /// [`GripperError::Disconnected`].
    pub async fn wait(self) -> Result<GripDone, GripperError> {
        match self.outcome.await {
            Ok(outcome) => outcome,
            Err(_) => Err(GripperError::Disconnected {
                peer: "gripper watcher".into(),
                reason: "the gripper's watcher ended without an outcome".into(),
            }),
        }
    }

    /// Waits at most `limit`; not done by then gives [`GripperError::Timeout`] (the gripper
    /// itself is not stopped).
    pub async fn wait_timeout(self, limit: Duration) -> Result<GripDone, GripperError> {
        match tokio::time::timeout(limit, self.wait()).await {
            Ok(outcome) => outcome,
            Err(_) => Err(GripperError::Timeout { after: limit }),
        }
    }
}

impl GripCompleter {
    /// Resolves the handle. Does nothing if the handle was dropped.
    pub fn complete(self, outcome: Result<GripDone, GripperError>) {
        // A dropped handle means nobody waits for this motion: nothing to tell.
        let _ = self.tx.send(outcome);
    }
}

/// A gripper. `Send + Sync`, `&self` everywhere; commands return at once with a
/// [`GripHandle`] to await.
pub trait Gripper: Send + Sync {
    /// What this backend can do.
    fn capabilities(&self) -> Capabilities;

    /// Opens fully.
    fn open(&self) -> Result<GripHandle, GripperError>;

    /// Closes as requested. A request the backend cannot honour (a width on a pneumatic
    /// gripper) is refused with [`GripperError::Refused`], never silently ignored.
    fn close(&self, request: CloseRequest) -> Result<GripHandle, GripperError>;

    /// The last known status.
    fn status(&self) -> Result<GripperStatus, GripperError>;

    /// Stops the fingers where they are. Always accepted when the gripper is reachable; a
    /// pending handle resolves with [`GripperError::Stopped`].
    fn stop(&self) -> Result<(), GripperError>;
}
