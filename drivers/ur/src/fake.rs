//! [`FakeArm`]: an [`Arm`] for tests of code that drives an arm (the safety wrappers, the
//! cell's sequencer). It records every command, reports a settable [`RobotState`], completes
//! motions at once or after a delay on the tokio clock (moving the state to the target), and
//! injects faults: fail the next N calls, disconnect, a protective or emergency stop (or the
//! program stopping) during the next motion, and a stale state.
//!
//! With a [`UrKinematics`] model ([`FakeArm::with_kinematics`]) a finished moveJ also sets the
//! TCP pose by FK, and a finished moveL sets the joints by IK nearest the current ones.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use crate::arm::{
    Arm, ArmError, Joints, MotionDone, MotionHandle, MotionParams, PoseVector, RobotMode, RobotState,
    SafetyMode,
};
use crate::kinematics::{UrKinematics, isometry_to_pose_vector, pose_vector_to_isometry};
use crate::safety::Clock;

/// `safety_status_bits` bit for "normal mode".
pub const SAFETY_BIT_NORMAL: u32 = 1 << 0;
/// `safety_status_bits` bit for "protective stopped".
pub const SAFETY_BIT_PROTECTIVE_STOP: u32 = 1 << 2;
/// `safety_status_bits` bit for "robot emergency stopped".
pub const SAFETY_BIT_ROBOT_EMERGENCY_STOP: u32 = 1 << 6;
/// `safety_status_bits` bit for "emergency stopped".
pub const SAFETY_BIT_EMERGENCY_STOP: u32 = 1 << 7;

/// A command the fake was given, with its arguments.
#[derive(Debug, Clone, PartialEq)]
pub enum ArmCommand {
    /// [`Arm::move_j`].
    MoveJ {
        /// Target joints.
        target_q: Joints,
        /// Speed, acceleration, blend.
        params: MotionParams,
    },
    /// [`Arm::move_l`].
    MoveL {
        /// Target TCP pose in the base frame.
        target_pose: PoseVector,
        /// Speed, acceleration, blend.
        params: MotionParams,
    },
    /// [`Arm::stop`].
    Stop {
        /// Deceleration.
        deceleration: f64,
    },
    /// [`Arm::set_digital_out`].
    SetDigitalOut {
        /// Pin 0-15.
        pin: u8,
        /// Level.
        on: bool,
    },
    /// [`Arm::set_tool_digital_out`].
    SetToolDigitalOut {
        /// Pin 0-1.
        pin: u8,
        /// Level.
        on: bool,
    },
    /// [`Arm::set_tcp`].
    SetTcp {
        /// TCP pose in the flange frame.
        tcp_from_flange: PoseVector,
    },
    /// [`Arm::set_payload`].
    SetPayload {
        /// Mass, kg.
        mass_kg: f64,
        /// Centre of gravity, m, flange frame.
        cog_m: [f64; 3],
    },
}

impl ArmCommand {
    /// True for the commands that move the arm (moveJ, moveL).
    pub fn is_motion(&self) -> bool {
        matches!(self, Self::MoveJ { .. } | Self::MoveL { .. })
    }
}

/// A fault the next motion runs into.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum MotionFault {
    /// Protective stop: safety mode PROTECTIVE_STOP, status bit 2; the handle gives
    /// [`ArmError::ProtectiveStop`].
    ProtectiveStop,
    /// Emergency stop: safety mode ROBOT_EMERGENCY_STOP, bits 6 and 7; the handle gives
    /// [`ArmError::EmergencyStop`].
    EmergencyStop,
    /// The control program stops: runtime state 1 (stopped); the handle gives
    /// [`ArmError::ProgramStopped`].
    ProgramStopped,
}

#[derive(Debug)]
struct Inner {
    commands: Vec<ArmCommand>,
    state: RobotState,
    kinematics: Option<UrKinematics>,
    clock: Option<Arc<dyn Clock>>,
    stale_since: Option<Duration>,
    motion_delay: Option<Duration>,
    fail_next: usize,
    disconnected: bool,
    next_fault: Option<(MotionFault, Duration)>,
    generation: u64,
    pending: Option<crate::arm::MotionCompleter>,
}

/// A fake arm. Cloning gives another handle to the same fake.
#[derive(Debug, Clone)]
pub struct FakeArm {
    // Shared with the tasks that finish delayed motions; short sections, no await.
    inner: Arc<Mutex<Inner>>,
}

impl Default for FakeArm {
    fn default() -> Self {
        Self::new()
    }
}

/// A RUNNING / NORMAL state with the control program playing, at the given joints.
pub fn running_state(q: Joints) -> RobotState {
    RobotState {
        controller_time: Duration::ZERO,
        received_at: Duration::ZERO,
        robot_mode: RobotMode::Running,
        safety_mode: SafetyMode::Normal,
        safety_status_bits: SAFETY_BIT_NORMAL,
        runtime_state: 2,
        actual_q: q,
        actual_qd: [0.0; 6],
        actual_tcp_pose: [0.0; 6],
        actual_tcp_speed: [0.0; 6],
        digital_output_bits: 0,
        digital_input_bits: 0,
    }
}

fn lock(inner: &Mutex<Inner>) -> std::sync::MutexGuard<'_, Inner> {
    // Plain values: a panicking holder cannot leave them half-updated.
    inner.lock().unwrap_or_else(PoisonError::into_inner)
}

impl FakeArm {
    /// A fake at all-zero joints, RUNNING / NORMAL, motions done at once.
    pub fn new() -> Self {
        Self::with_state(running_state([0.0; 6]))
    }

    /// A fake reporting `state`.
    pub fn with_state(state: RobotState) -> Self {
        Self {
            inner: Arc::new(Mutex::new(Inner {
                commands: Vec::new(),
                state,
                kinematics: None,
                clock: None,
                stale_since: None,
                motion_delay: None,
                fail_next: 0,
                disconnected: false,
                next_fault: None,
                generation: 0,
                pending: None,
            })),
        }
    }

    /// Uses `kinematics` to keep joints and TCP pose consistent after motions, and sets the
    /// TCP pose of the current joints now.
    pub fn with_kinematics(self, kinematics: UrKinematics) -> Self {
        {
            let mut inner = lock(&self.inner);
            inner.state.actual_tcp_pose =
                isometry_to_pose_vector(&kinematics.forward_tcp(&inner.state.actual_q));
            inner.kinematics = Some(kinematics);
        }
        self
    }

    /// Stamps `received_at` of every reported state with `clock` (unless the state is made
    /// stale with [`FakeArm::set_stale`]).
    pub fn with_clock(self, clock: Arc<dyn Clock>) -> Self {
        lock(&self.inner).clock = Some(clock);
        self
    }

    /// Every command so far, in order (refused-by-fault calls included).
    pub fn commands(&self) -> Vec<ArmCommand> {
        lock(&self.inner).commands.clone()
    }

    /// Only the motion commands so far.
    pub fn motions(&self) -> Vec<ArmCommand> {
        lock(&self.inner)
            .commands
            .iter()
            .filter(|c| c.is_motion())
            .cloned()
            .collect()
    }

    /// Forgets the recorded commands.
    pub fn clear_commands(&self) {
        lock(&self.inner).commands.clear();
    }

    /// Replaces the reported state.
    pub fn set_state(&self, state: RobotState) {
        lock(&self.inner).state = state;
    }

    /// Changes the reported state in place.
    pub fn update_state(&self, f: impl FnOnce(&mut RobotState)) {
        f(&mut lock(&self.inner).state);
    }

    /// Motions take this long on the tokio clock; `None`: done at once.
    pub fn set_motion_delay(&self, delay: Option<Duration>) {
        lock(&self.inner).motion_delay = delay;
    }

    /// The next `n` calls (of any kind) fail with [`ArmError::Protocol`].
    pub fn fail_next(&self, n: usize) {
        lock(&self.inner).fail_next = n;
    }

    /// While true every call fails with [`ArmError::Disconnected`], and a motion in progress
    /// ends with it.
    pub fn set_disconnected(&self, disconnected: bool) {
        let mut inner = lock(&self.inner);
        inner.disconnected = disconnected;
        if disconnected && let Some(pending) = inner.pending.take() {
            pending.complete(Err(disconnected_error()));
        }
    }

    /// The next motion runs into `fault` after `after` (tokio clock): the state changes as
    /// the fault says and the motion's handle resolves with its error.
    pub fn inject_motion_fault(&self, fault: MotionFault, after: Duration) {
        lock(&self.inner).next_fault = Some((fault, after));
    }

    /// A stale state: while true, `received_at` no longer advances with the clock and motions
    /// no longer show in the reported state.
    pub fn set_stale(&self, stale: bool) {
        let mut inner = lock(&self.inner);
        inner.stale_since = if stale { Some(stamp(&inner)) } else { None };
    }

    fn enter(&self, command: ArmCommand) -> Result<(), ArmError> {
        let mut inner = lock(&self.inner);
        inner.commands.push(command);
        if inner.disconnected {
            return Err(disconnected_error());
        }
        if inner.fail_next > 0 {
            inner.fail_next -= 1;
            return Err(ArmError::Protocol(
                "failure injected by FakeArm::fail_next".into(),
            ));
        }
        Ok(())
    }

    fn start_motion(&self, finish: Finish) -> MotionHandle {
        let (handle, completer) = MotionHandle::pending();
        let (generation, delay, fault) = {
            let mut inner = lock(&self.inner);
            if let Some(previous) = inner.pending.take() {
                previous.complete(Err(ArmError::Stopped));
            }
            inner.generation += 1;
            let fault = inner.next_fault.take();
            (inner.generation, inner.motion_delay, fault)
        };
        let inner = Arc::clone(&self.inner);
        match (fault, delay) {
            (None, None) => {
                let outcome = apply_finish(&mut lock(&inner), &finish);
                completer.complete(outcome);
            }
            (fault, delay) => {
                lock(&inner).pending = Some(completer);
                let wait = match fault {
                    Some((_, after)) => after,
                    None => delay.unwrap_or_default(),
                };
                tokio::spawn(async move {
                    tokio::time::sleep(wait).await;
                    let mut guard = lock(&inner);
                    if guard.generation != generation {
                        return;
                    }
                    let Some(completer) = guard.pending.take() else {
                        return;
                    };
                    let outcome = match fault {
                        Some((fault, _)) => Err(apply_fault(&mut guard, fault)),
                        None => apply_finish(&mut guard, &finish),
                    };
                    drop(guard);
                    completer.complete(outcome);
                });
            }
        }
        handle
    }
}

fn disconnected_error() -> ArmError {
    ArmError::Disconnected {
        peer: "fake arm".into(),
        reason: "disconnect injected".into(),
    }
}

fn stamp(inner: &Inner) -> Duration {
    match (&inner.clock, inner.stale_since) {
        (_, Some(frozen)) => frozen,
        (Some(clock), None) => clock.now(),
        (None, None) => inner.state.received_at,
    }
}

#[derive(Debug, Clone, Copy)]
enum Finish {
    Joints(Joints),
    Pose(PoseVector),
}

fn apply_finish(inner: &mut Inner, finish: &Finish) -> Result<MotionDone, ArmError> {
    let (q, pose) = match *finish {
        Finish::Joints(q) => {
            let pose = match &inner.kinematics {
                Some(k) => isometry_to_pose_vector(&k.forward_tcp(&q)),
                None => inner.state.actual_tcp_pose,
            };
            (q, pose)
        }
        Finish::Pose(pose) => {
            let q = match &inner.kinematics {
                Some(k) => k
                    .inverse_tcp(&pose_vector_to_isometry(&pose), &inner.state.actual_q)
                    .map_err(|e| ArmError::Refused {
                        reason: format!("fake arm cannot reach the moveL target: {e}"),
                    })?,
                None => inner.state.actual_q,
            };
            (q, pose)
        }
    };
    if inner.stale_since.is_none() {
        inner.state.actual_q = q;
        inner.state.actual_tcp_pose = pose;
    }
    Ok(MotionDone {
        final_q: q,
        final_tcp_pose: pose,
    })
}

fn apply_fault(inner: &mut Inner, fault: MotionFault) -> ArmError {
    let state = &mut inner.state;
    match fault {
        MotionFault::ProtectiveStop => {
            state.safety_mode = SafetyMode::ProtectiveStop;
            state.safety_status_bits =
                (state.safety_status_bits & !SAFETY_BIT_NORMAL) | SAFETY_BIT_PROTECTIVE_STOP;
            ArmError::ProtectiveStop
        }
        MotionFault::EmergencyStop => {
            state.safety_mode = SafetyMode::RobotEmergencyStop;
            state.safety_status_bits = (state.safety_status_bits & !SAFETY_BIT_NORMAL)
                | SAFETY_BIT_ROBOT_EMERGENCY_STOP
                | SAFETY_BIT_EMERGENCY_STOP;
            ArmError::EmergencyStop
        }
        MotionFault::ProgramStopped => {
            state.runtime_state = 1;
            ArmError::ProgramStopped
        }
    }
}

impl Arm for FakeArm {
    fn state(&self) -> Result<RobotState, ArmError> {
        let inner = lock(&self.inner);
        if inner.disconnected {
            return Err(disconnected_error());
        }
        let mut state = inner.state.clone();
        state.received_at = stamp(&inner);
        Ok(state)
    }

    fn move_j(&self, target_q: Joints, params: MotionParams) -> Result<MotionHandle, ArmError> {
        self.enter(ArmCommand::MoveJ { target_q, params })?;
        Ok(self.start_motion(Finish::Joints(target_q)))
    }

    fn move_l(&self, target_pose: PoseVector, params: MotionParams) -> Result<MotionHandle, ArmError> {
        self.enter(ArmCommand::MoveL { target_pose, params })?;
        Ok(self.start_motion(Finish::Pose(target_pose)))
    }

    fn stop(&self, deceleration: f64) -> Result<(), ArmError> {
        self.enter(ArmCommand::Stop { deceleration })?;
        let mut inner = lock(&self.inner);
        inner.generation += 1;
        if let Some(pending) = inner.pending.take() {
            pending.complete(Err(ArmError::Stopped));
        }
        Ok(())
    }

    fn set_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError> {
        self.enter(ArmCommand::SetDigitalOut { pin, on })?;
        if pin > 15 {
            return Err(ArmError::Refused {
                reason: format!("digital output {pin} does not exist (0-15)"),
            });
        }
        let mut inner = lock(&self.inner);
        let bits = &mut inner.state.digital_output_bits;
        if on {
            *bits |= 1 << pin;
        } else {
            *bits &= !(1 << pin);
        }
        Ok(())
    }

    fn set_tool_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError> {
        self.enter(ArmCommand::SetToolDigitalOut { pin, on })?;
        if pin > 1 {
            return Err(ArmError::Refused {
                reason: format!("tool digital output {pin} does not exist (0-1)"),
            });
        }
        // RTDE reports tool outputs as bits 16-17 of actual_digital_output_bits.
        let bit = 16 + u32::from(pin);
        let mut inner = lock(&self.inner);
        let bits = &mut inner.state.digital_output_bits;
        if on {
            *bits |= 1 << bit;
        } else {
            *bits &= !(1 << bit);
        }
        Ok(())
    }

    fn set_tcp(&self, tcp_from_flange: PoseVector) -> Result<(), ArmError> {
        self.enter(ArmCommand::SetTcp { tcp_from_flange })?;
        let mut inner = lock(&self.inner);
        if let Some(k) = inner.kinematics {
            let k = k.with_tcp(pose_vector_to_isometry(&tcp_from_flange));
            inner.state.actual_tcp_pose = isometry_to_pose_vector(&k.forward_tcp(&inner.state.actual_q));
            inner.kinematics = Some(k);
        }
        Ok(())
    }

    fn set_payload(&self, mass_kg: f64, cog_m: [f64; 3]) -> Result<(), ArmError> {
        self.enter(ArmCommand::SetPayload { mass_kg, cog_m })
    }
}
