//! The [`Arm`] trait, the robot state it reports, and the handle a motion returns.
//!
//! Starting a motion and waiting for it are two things: [`Arm::move_j`] and [`Arm::move_l`]
//! return a [`MotionHandle`] at once; awaiting [`MotionHandle::wait`] resolves when the
//! controller reports the motion done and errors on a protective stop, an emergency stop, the
//! control program stopping, or a timeout. Dropping a handle does **not** stop the motion: the
//! arm goes on to the target; call [`Arm::stop`] to stop it.

use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::sync::oneshot;

/// Six joint angles, radians, base to wrist 3.
pub type Joints = [f64; 6];

/// A UR pose vector `[x, y, z, rx, ry, rz]`: position in metres, rotation vector in radians,
/// of the TCP in the robot base frame.
pub type PoseVector = [f64; 6];

/// Robot mode as RTDE's `robot_mode` reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum RobotMode {
    /// -1: no controller.
    NoController,
    /// 0: disconnected.
    Disconnected,
    /// 1: confirm safety.
    ConfirmSafety,
    /// 2: booting.
    Booting,
    /// 3: power off.
    PowerOff,
    /// 4: power on.
    PowerOn,
    /// 5: idle (powered, brakes engaged).
    Idle,
    /// 6: backdrive.
    Backdrive,
    /// 7: running (brakes released).
    Running,
    /// 8: updating firmware.
    UpdatingFirmware,
}

impl RobotMode {
    /// The mode for RTDE's integer code, `None` for an unknown code.
    pub fn from_code(code: i32) -> Option<Self> {
        Some(match code {
            -1 => Self::NoController,
            0 => Self::Disconnected,
            1 => Self::ConfirmSafety,
            2 => Self::Booting,
            3 => Self::PowerOff,
            4 => Self::PowerOn,
            5 => Self::Idle,
            6 => Self::Backdrive,
            7 => Self::Running,
            8 => Self::UpdatingFirmware,
            _ => return None,
        })
    }

    /// RTDE's integer code for this mode.
    pub fn code(self) -> i32 {
        match self {
            Self::NoController => -1,
            Self::Disconnected => 0,
            Self::ConfirmSafety => 1,
            Self::Booting => 2,
            Self::PowerOff => 3,
            Self::PowerOn => 4,
            Self::Idle => 5,
            Self::Backdrive => 6,
            Self::Running => 7,
            Self::UpdatingFirmware => 8,
        }
    }
}

/// Safety mode as RTDE's `safety_mode` reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum SafetyMode {
    /// 1: normal.
    Normal,
    /// 2: reduced.
    Reduced,
    /// 3: protective stop.
    ProtectiveStop,
    /// 4: recovery.
    Recovery,
    /// 5: safeguard stop.
    SafeguardStop,
    /// 6: system emergency stop.
    SystemEmergencyStop,
    /// 7: robot emergency stop.
    RobotEmergencyStop,
    /// 8: violation.
    Violation,
    /// 9: fault.
    Fault,
    /// 10: validate joint id.
    ValidateJointId,
    /// 11: undefined safety mode.
    Undefined,
    /// 12: automatic mode safeguard stop.
    AutomaticModeSafeguardStop,
    /// 13: system three-position enabling stop.
    SystemThreePositionEnablingStop,
}

impl SafetyMode {
    /// The mode for RTDE's integer code, `None` for an unknown code.
    pub fn from_code(code: i32) -> Option<Self> {
        Some(match code {
            1 => Self::Normal,
            2 => Self::Reduced,
            3 => Self::ProtectiveStop,
            4 => Self::Recovery,
            5 => Self::SafeguardStop,
            6 => Self::SystemEmergencyStop,
            7 => Self::RobotEmergencyStop,
            8 => Self::Violation,
            9 => Self::Fault,
            10 => Self::ValidateJointId,
            11 => Self::Undefined,
            12 => Self::AutomaticModeSafeguardStop,
            13 => Self::SystemThreePositionEnablingStop,
            _ => return None,
        })
    }

    /// RTDE's integer code for this mode.
    pub fn code(self) -> i32 {
        match self {
            Self::Normal => 1,
            Self::Reduced => 2,
            Self::ProtectiveStop => 3,
            Self::Recovery => 4,
            Self::SafeguardStop => 5,
            Self::SystemEmergencyStop => 6,
            Self::RobotEmergencyStop => 7,
            Self::Violation => 8,
            Self::Fault => 9,
            Self::ValidateJointId => 10,
            Self::Undefined => 11,
            Self::AutomaticModeSafeguardStop => 12,
            Self::SystemThreePositionEnablingStop => 13,
        }
    }

    /// True for the emergency-stop modes.
    pub fn is_emergency_stop(self) -> bool {
        matches!(self, Self::SystemEmergencyStop | Self::RobotEmergencyStop)
    }
}

/// A snapshot of the robot, as valid at `controller_time`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotState {
    /// The controller's clock (RTDE `timestamp`) when this state was valid.
    pub controller_time: Duration,
    /// When this process received it, on its monotonic clock (time since the client started).
    pub received_at: Duration,
    /// Robot mode.
    pub robot_mode: RobotMode,
    /// Safety mode.
    pub safety_mode: SafetyMode,
    /// RTDE `safety_status_bits` (bit 2 protective stop, bit 7 emergency stop...).
    pub safety_status_bits: u32,
    /// RTDE `runtime_state`: 0 stopping, 1 stopped, 2 playing, 3 pausing, 4 paused, 5 resuming.
    pub runtime_state: u32,
    /// Actual joint positions, radians.
    pub actual_q: Joints,
    /// Actual joint speeds, rad/s.
    pub actual_qd: Joints,
    /// Actual TCP pose in the base frame.
    pub actual_tcp_pose: PoseVector,
    /// Actual TCP speed `[vx, vy, vz, wx, wy, wz]`, m/s and rad/s.
    pub actual_tcp_speed: [f64; 6],
    /// Standard and configurable digital outputs as RTDE's `actual_digital_output_bits`.
    pub digital_output_bits: u64,
    /// Digital inputs as RTDE's `actual_digital_input_bits`.
    pub digital_input_bits: u64,
}

/// Speed, acceleration and blend of a motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotionParams {
    /// Joint speed (rad/s) for moveJ, TCP speed (m/s) for moveL.
    pub speed: f64,
    /// Joint acceleration (rad/s²) for moveJ, TCP acceleration (m/s²) for moveL.
    pub acceleration: f64,
    /// Blend radius, metres (0: stop at the target).
    pub blend_m: f64,
}

/// How a motion ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionDone {
    /// Joints when the controller reported the motion done.
    pub final_q: Joints,
    /// TCP pose then.
    pub final_tcp_pose: PoseVector,
}

/// Errors from arms, their safety wrappers and their transports.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ArmError {
    /// The connection to the controller is gone.
    #[error("disconnected from {peer}: {reason}")]
    Disconnected {
        /// Address of the controller.
        peer: String,
        /// What happened.
        reason: String,
    },
    /// A protective stop happened; nothing moves until an explicit re-arm.
    #[error("protective stop")]
    ProtectiveStop,
    /// An emergency stop happened; nothing moves until an explicit re-arm.
    #[error("emergency stop")]
    EmergencyStop,
    /// The control program on the controller is not running.
    #[error("control program stopped")]
    ProgramStopped,
    /// The motion did not finish in time.
    #[error("motion not done after {after:?}")]
    Timeout {
        /// How long we waited.
        after: Duration,
    },
    /// A safety rule refused the command; nothing was sent.
    #[error("refused: {reason}")]
    Refused {
        /// Which rule, with the numbers.
        reason: String,
    },
    /// The robot state is older than allowed.
    #[error("robot state is stale: last one {age:?} old")]
    Stale {
        /// Age of the newest state.
        age: Duration,
    },
    /// The controller answered something we did not expect.
    #[error("protocol: {0}")]
    Protocol(String),
    /// The motion was stopped by [`Arm::stop`].
    #[error("motion stopped")]
    Stopped,
    /// A configuration value is invalid.
    #[error("config `{key}`: {reason}")]
    Config {
        /// The key, as written in the config file.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// The handle a motion returns. Await [`MotionHandle::wait`] for the outcome.
///
/// Dropping it does not stop the motion; use [`Arm::stop`].
#[must_use = "a motion handle must be awaited to learn whether the motion finished"]
#[derive(Debug)]
pub struct MotionHandle {
    outcome: oneshot::Receiver<Result<MotionDone, ArmError>>,
}

/// The sending side of a [`MotionHandle`], held by whoever watches the motion.
#[derive(Debug)]
pub struct MotionCompleter {
    tx: oneshot::Sender<Result<MotionDone, ArmError>>,
}

impl MotionHandle {
    /// A pending handle and the completer that resolves it.
    pub fn pending() -> (Self, MotionCompleter) {
        let (tx, rx) = oneshot::channel();
        (Self { outcome: rx }, MotionCompleter { tx })
    }

    /// A handle that is already resolved (a refused command, a fake).
    pub fn ready(outcome: Result<MotionDone, ArmError>) -> Self {
        let (handle, completer) = Self::pending();
        completer.complete(outcome);
        handle
    }

    /// Waits for the motion's outcome. A completer dropped without an answer reads as
    /// [`ArmError::Disconnected`].
    pub async fn wait(self) -> Result<MotionDone, ArmError> {
        match self.outcome.await {
            Ok(outcome) => outcome,
            Err(_) => Err(ArmError::Disconnected {
                peer: "motion watcher".into(),
                reason: "the motion's watcher ended without an outcome".into(),
            }),
        }
    }

    /// Waits at most `limit`; a motion not done by then gives [`ArmError::Timeout`] (the motion
    /// itself is not stopped).
    pub async fn wait_timeout(self, limit: Duration) -> Result<MotionDone, ArmError> {
        match tokio::time::timeout(limit, self.wait()).await {
            Ok(outcome) => outcome,
            Err(_) => Err(ArmError::Timeout { after: limit }),
        }
    }
}

impl MotionCompleter {
    /// Resolves the handle. Does nothing if the handle was dropped.
    pub fn complete(self, outcome: Result<MotionDone, ArmError>) {
        // The handle may have been dropped on purpose (fire-and-forget motion): nothing to tell.
        let _ = self.tx.send(outcome);
    }

    /// True when the handle was dropped.
    pub fn is_abandoned(&self) -> bool {
        self.tx.is_closed()
    }
}

/// A robot arm. `Send + Sync`, `&self` everywhere: one task owns the connection and the trait
/// methods talk to it. Commands return at once; motions return a [`MotionHandle`].
pub trait Arm: Send + Sync {
    /// The newest robot state. Errors when none has arrived or the connection is gone.
    fn state(&self) -> Result<RobotState, ArmError>;

    /// Moves to joint positions (linear in joint space).
    fn move_j(&self, target_q: Joints, params: MotionParams) -> Result<MotionHandle, ArmError>;

    /// Moves the TCP along a straight line to a pose in the base frame.
    fn move_l(&self, target_pose: PoseVector, params: MotionParams) -> Result<MotionHandle, ArmError>;

    /// Stops any motion with the given deceleration (rad/s² for joints, m/s² for the TCP).
    /// Always accepted: safety wrappers never refuse a stop.
    fn stop(&self, deceleration: f64) -> Result<(), ArmError>;

    /// Sets a standard digital output (0-7) or configurable digital output (8-15).
    fn set_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError>;

    /// Sets a tool digital output (0-1).
    fn set_tool_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError>;

    /// Sets the TCP offset from the flange, a pose vector.
    fn set_tcp(&self, tcp_from_flange: PoseVector) -> Result<(), ArmError>;

    /// Sets the payload mass (kg) and centre of gravity (m, flange frame).
    fn set_payload(&self, mass_kg: f64, cog_m: [f64; 3]) -> Result<(), ArmError>;
}
