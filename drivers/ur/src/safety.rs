//! Safety rules as wrappers that implement [`Arm`] over any inner [`Arm`], stacked when the
//! daemon is wired. A refused command is never sent to the inner arm and gives
//! [`ArmError::Refused`] (or [`ArmError::Stale`]) naming the rule and the numbers. `stop()` is
//! never refused by any wrapper.
//!
//! - [`StateGuard`]: refuses motions when the newest robot state is older than a limit (on a
//!   [`Clock`] passed in) or the robot is not RUNNING with safety NORMAL and the program
//!   playing; latches on a protective or emergency stop seen in the state or in a motion's
//!   outcome, after which nothing moves (motions and digital outputs refused) until
//!   [`StateGuard::rearm`] succeeds on a fresh RUNNING/NORMAL state.
//! - [`SpeedLimiter`]: caps joint speed/acceleration for moveJ and TCP speed/acceleration for
//!   moveL (refusing above them, never silently slowing), rejects non-finite parameters.
//! - [`JointLimitGuard`]: moveJ targets within joint limits; for moveL every sample of the
//!   straight path solved by IK continuously from the current joints, within the limits,
//!   without crossing the wrist or elbow singularity (a sign change of sin θ5 or sin θ3
//!   between samples) and without a jump of more than 0.5 rad between samples.
//! - [`WorkspaceGuard`]: the TCP stays inside an axis-aligned box in the base frame: the moveL
//!   target and samples of its straight path, the moveJ target's FK and samples of the
//!   joint-space path.
//!
//! [`SafetyConfig::wrap`] builds the usual stack.

use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3, Translation3};
use serde::{Deserialize, Serialize};

use crate::arm::{
    Arm, ArmError, Joints, MotionHandle, MotionParams, PoseVector, RobotMode, RobotState, SafetyMode,
};
use crate::kinematics::{JointLimits, UrKinematics, pose_vector_to_isometry};

/// `safety_status_bits` bit 2: protective stopped.
const BIT_PROTECTIVE: u32 = 1 << 2;
/// `safety_status_bits` bit 7: emergency stopped.
const BIT_EMERGENCY: u32 = 1 << 7;

/// A monotonic clock, as time since some fixed start. The safety wrappers compare it with
/// [`RobotState::received_at`], so it must be the clock the arm client stamps states with.
pub trait Clock: Send + Sync + fmt::Debug {
    /// Time since the clock's start.
    fn now(&self) -> Duration;
}

/// The process's monotonic clock, as time since [`MonotonicClock::new`].
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    start: Instant,
}

impl MonotonicClock {
    /// A clock starting now.
    pub fn new() -> Self {
        Self {
            start: Instant::now(),
        }
    }

    /// A clock whose zero is `start`.
    pub fn starting_at(start: Instant) -> Self {
        Self { start }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Duration {
        self.start.elapsed()
    }
}

/// A clock set by hand, for tests.
#[derive(Debug, Default)]
pub struct ManualClock {
    nanos: AtomicU64,
}

impl ManualClock {
    /// A clock at `now`.
    pub fn new(now: Duration) -> Self {
        let clock = Self::default();
        clock.set(now);
        clock
    }

    /// Sets the time.
    pub fn set(&self, now: Duration) {
        self.nanos
            .store(now.as_nanos().min(u128::from(u64::MAX)) as u64, Ordering::SeqCst);
    }

    /// Moves the time on.
    pub fn advance(&self, by: Duration) {
        self.nanos
            .fetch_add(by.as_nanos().min(u128::from(u64::MAX)) as u64, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.nanos.load(Ordering::SeqCst))
    }
}

fn refused(reason: String) -> ArmError {
    tracing::warn!(%reason, "safety: command refused");
    ArmError::Refused { reason }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // Plain values: a panicking holder cannot leave them half-updated.
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The stop a state shows, if any.
fn stop_in_state(state: &RobotState) -> Option<&'static str> {
    if state.safety_mode.is_emergency_stop() || state.safety_status_bits & BIT_EMERGENCY != 0 {
        Some("emergency stop")
    } else if state.safety_mode == SafetyMode::ProtectiveStop
        || state.safety_status_bits & BIT_PROTECTIVE != 0
    {
        Some("protective stop")
    } else {
        None
    }
}

/// Refuses motions on a stale or not-running robot and latches after protective and
/// emergency stops. See the [module docs](self).
#[derive(Debug)]
pub struct StateGuard<A> {
    inner: A,
    clock: Arc<dyn Clock>,
    max_state_age: Duration,
    // Why the guard is latched (None: not latched). Set from `&self` methods and from the tasks
    // that watch motion outcomes; short sections, no await.
    latched: Arc<Mutex<Option<String>>>,
}

impl<A: Arm + 'static> StateGuard<A> {
    /// Guards `inner`: states older than `max_state_age` on `clock` are stale.
    pub fn new(inner: A, clock: Arc<dyn Clock>, max_state_age: Duration) -> Self {
        Self {
            inner,
            clock,
            max_state_age,
            latched: Arc::new(Mutex::new(None)),
        }
    }

    /// The wrapped arm.
    pub fn inner(&self) -> &A {
        &self.inner
    }

    /// Why the guard is latched, or `None` when it is not.
    pub fn latched(&self) -> Option<String> {
        lock(&self.latched).clone()
    }

    /// Clears the latch after a stop. Requires a fresh state, RUNNING with safety NORMAL and no
    /// stop bits; otherwise refused, and the latch stays.
    pub fn rearm(&self) -> Result<(), ArmError> {
        let state = self.fresh_state()?;
        if let Some(stop) = stop_in_state(&state) {
            return Err(refused(format!("cannot re-arm: the robot still shows a {stop}")));
        }
        check_running(&state).map_err(|reason| refused(format!("cannot re-arm: {reason}")))?;
        if let Some(reason) = lock(&self.latched).take() {
            tracing::info!(was = %reason, "safety: re-armed");
        }
        Ok(())
    }

    fn latch(&self, reason: String) {
        let mut latched = lock(&self.latched);
        if latched.is_none() {
            tracing::warn!(%reason, "safety: latched, nothing moves until re-armed");
            *latched = Some(reason);
        }
    }

    fn fresh_state(&self) -> Result<RobotState, ArmError> {
        let state = self.inner.state()?;
        if let Some(stop) = stop_in_state(&state) {
            self.latch(format!("{stop} seen in the robot state"));
        }
        let age = self.clock.now().saturating_sub(state.received_at);
        if age > self.max_state_age {
            tracing::warn!(?age, limit = ?self.max_state_age, "safety: robot state is stale");
            return Err(ArmError::Stale { age });
        }
        Ok(state)
    }

    fn check_not_latched(&self) -> Result<(), ArmError> {
        match lock(&self.latched).as_ref() {
            Some(reason) => Err(refused(format!("latched after {reason}: re-arm first"))),
            None => Ok(()),
        }
    }

    fn check_motion(&self) -> Result<(), ArmError> {
        let state = self.fresh_state()?;
        self.check_not_latched()?;
        check_running(&state).map_err(refused)
    }

    fn watch(&self, handle: MotionHandle) -> Result<MotionHandle, ArmError> {
        let runtime = tokio::runtime::Handle::try_current()
            .map_err(|_| refused("the state guard needs a tokio runtime to watch motions".into()))?;
        let (outer, completer) = MotionHandle::pending();
        let latched = Arc::clone(&self.latched);
        runtime.spawn(async move {
            let outcome = handle.wait().await;
            let stop = match &outcome {
                Err(ArmError::ProtectiveStop) => Some("protective stop during a motion"),
                Err(ArmError::EmergencyStop) => Some("emergency stop during a motion"),
                _ => None,
            };
            if let Some(reason) = stop {
                let mut latched = lock(&latched);
                if latched.is_none() {
                    tracing::warn!(reason, "safety: latched, nothing moves until re-armed");
                    *latched = Some(reason.to_string());
                }
            }
            completer.complete(outcome);
        });
        Ok(outer)
    }
}

fn check_running(state: &RobotState) -> Result<(), String> {
    if state.robot_mode != RobotMode::Running {
        return Err(format!("robot mode is {:?}, not Running", state.robot_mode));
    }
    if state.safety_mode != SafetyMode::Normal {
        return Err(format!("safety mode is {:?}, not Normal", state.safety_mode));
    }
    Ok(())
}

impl<A: Arm + 'static> Arm for StateGuard<A> {
    fn state(&self) -> Result<RobotState, ArmError> {
        let state = self.inner.state()?;
        if let Some(stop) = stop_in_state(&state) {
            self.latch(format!("{stop} seen in the robot state"));
        }
        Ok(state)
    }

    fn move_j(&self, target_q: Joints, params: MotionParams) -> Result<MotionHandle, ArmError> {
        self.check_motion()?;
        let handle = self.inner.move_j(target_q, params)?;
        self.watch(handle)
    }

    fn move_l(&self, target_pose: PoseVector, params: MotionParams) -> Result<MotionHandle, ArmError> {
        self.check_motion()?;
        let handle = self.inner.move_l(target_pose, params)?;
        self.watch(handle)
    }

    fn stop(&self, deceleration: f64) -> Result<(), ArmError> {
        self.inner.stop(deceleration)
    }

    fn set_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError> {
        self.check_not_latched()?;
        self.inner.set_digital_out(pin, on)
    }

    fn set_tool_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError> {
        self.check_not_latched()?;
        self.inner.set_tool_digital_out(pin, on)
    }

    fn set_tcp(&self, tcp_from_flange: PoseVector) -> Result<(), ArmError> {
        self.inner.set_tcp(tcp_from_flange)
    }

    fn set_payload(&self, mass_kg: f64, cog_m: [f64; 3]) -> Result<(), ArmError> {
        self.inner.set_payload(mass_kg, cog_m)
    }
}

/// Speed and acceleration caps, refused above (never silently slowed).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedLimits {
    /// Largest moveJ joint speed, rad/s.
    pub max_joint_speed_rad_s: f64,
    /// Largest moveJ joint acceleration, rad/s².
    pub max_joint_acceleration_rad_s2: f64,
    /// Largest moveL TCP speed, m/s.
    pub max_tcp_speed_m_s: f64,
    /// Largest moveL TCP acceleration, m/s².
    pub max_tcp_acceleration_m_s2: f64,
    /// Largest blend radius, metres.
    pub max_blend_m: f64,
}

/// Caps motion speeds and accelerations. See the [module docs](self).
#[derive(Debug)]
pub struct SpeedLimiter<A> {
    inner: A,
    limits: SpeedLimits,
}

impl<A: Arm> SpeedLimiter<A> {
    /// Caps `inner`'s motions at `limits`.
    pub fn new(inner: A, limits: SpeedLimits) -> Self {
        Self { inner, limits }
    }

    /// The wrapped arm.
    pub fn inner(&self) -> &A {
        &self.inner
    }

    fn check(
        &self,
        params: &MotionParams,
        kind: &str,
        max_speed: (f64, &str),
        max_acc: (f64, &str),
    ) -> Result<(), ArmError> {
        let values = [params.speed, params.acceleration, params.blend_m];
        if values.iter().any(|v| !v.is_finite()) {
            return Err(refused(format!(
                "{kind}: parameters must be finite, got {params:?}"
            )));
        }
        if params.speed <= 0.0 || params.acceleration <= 0.0 || params.blend_m < 0.0 {
            return Err(refused(format!(
                "{kind}: speed and acceleration must be positive and blend not negative, got {params:?}"
            )));
        }
        if params.speed > max_speed.0 {
            return Err(refused(format!(
                "{kind}: speed {} {} above the cap {} {}",
                params.speed, max_speed.1, max_speed.0, max_speed.1
            )));
        }
        if params.acceleration > max_acc.0 {
            return Err(refused(format!(
                "{kind}: acceleration {} {} above the cap {} {}",
                params.acceleration, max_acc.1, max_acc.0, max_acc.1
            )));
        }
        if params.blend_m > self.limits.max_blend_m {
            return Err(refused(format!(
                "{kind}: blend {} m above the cap {} m",
                params.blend_m, self.limits.max_blend_m
            )));
        }
        Ok(())
    }
}

impl<A: Arm> Arm for SpeedLimiter<A> {
    fn state(&self) -> Result<RobotState, ArmError> {
        self.inner.state()
    }

    fn move_j(&self, target_q: Joints, params: MotionParams) -> Result<MotionHandle, ArmError> {
        let l = &self.limits;
        self.check(
            &params,
            "moveJ",
            (l.max_joint_speed_rad_s, "rad/s"),
            (l.max_joint_acceleration_rad_s2, "rad/s²"),
        )?;
        self.inner.move_j(target_q, params)
    }

    fn move_l(&self, target_pose: PoseVector, params: MotionParams) -> Result<MotionHandle, ArmError> {
        let l = &self.limits;
        self.check(
            &params,
            "moveL",
            (l.max_tcp_speed_m_s, "m/s"),
            (l.max_tcp_acceleration_m_s2, "m/s²"),
        )?;
        self.inner.move_l(target_pose, params)
    }

    fn stop(&self, deceleration: f64) -> Result<(), ArmError> {
        self.inner.stop(deceleration)
    }

    fn set_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError> {
        self.inner.set_digital_out(pin, on)
    }

    fn set_tool_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError> {
        self.inner.set_tool_digital_out(pin, on)
    }

    fn set_tcp(&self, tcp_from_flange: PoseVector) -> Result<(), ArmError> {
        self.inner.set_tcp(tcp_from_flange)
    }

    fn set_payload(&self, mass_kg: f64, cog_m: [f64; 3]) -> Result<(), ArmError> {
        self.inner.set_payload(mass_kg, cog_m)
    }
}

/// Samples of the straight TCP path from `from` to `to`, both ends included, at most `step_m`
/// apart in position and 0.05 rad apart in rotation.
fn straight_path(from: &Isometry3<f64>, to: &Isometry3<f64>, step_m: f64) -> Vec<Isometry3<f64>> {
    let distance = (to.translation.vector - from.translation.vector).norm();
    let angle = from.rotation.angle_to(&to.rotation);
    let n = ((distance / step_m).ceil().max((angle / 0.05).ceil()) as usize).clamp(1, 100_000);
    (0..=n)
        .map(|i| {
            let t = i as f64 / n as f64;
            let position = from.translation.vector.lerp(&to.translation.vector, t);
            let rotation = from.rotation.slerp(&to.rotation, t);
            Isometry3::from_parts(Translation3::from(position), rotation)
        })
        .collect()
}

/// Samples of the joint-space path from `from` to `to`, ends included, at most `step_rad`
/// apart on every joint.
fn joint_path(from: &Joints, to: &Joints, step_rad: f64) -> Vec<Joints> {
    let largest = (0..6).map(|j| (to[j] - from[j]).abs()).fold(0.0, f64::max);
    let n = ((largest / step_rad).ceil() as usize).clamp(1, 100_000);
    (0..=n)
        .map(|i| {
            let t = i as f64 / n as f64;
            std::array::from_fn(|j| from[j] + (to[j] - from[j]) * t)
        })
        .collect()
}

fn finite_or_refuse(what: &str, values: &[f64; 6]) -> Result<(), ArmError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(refused(format!("{what} is not finite: {values:?}")))
    }
}

/// Keeps moveJ targets within joint limits and moveL paths solvable within them. See the
/// [module docs](self).
#[derive(Debug)]
pub struct JointLimitGuard<A> {
    inner: A,
    // The TCP offset changes with `set_tcp`; short sections, no await.
    kinematics: Mutex<UrKinematics>,
    limits: JointLimits,
    path_step_m: f64,
}

impl<A: Arm> JointLimitGuard<A> {
    /// Guards `inner` with `limits`; moveL paths are solved with `kinematics` (whose TCP offset
    /// follows `set_tcp`) at samples `path_step_m` apart.
    pub fn new(inner: A, kinematics: UrKinematics, limits: JointLimits, path_step_m: f64) -> Self {
        Self {
            inner,
            kinematics: Mutex::new(kinematics),
            limits,
            path_step_m,
        }
    }

    /// The wrapped arm.
    pub fn inner(&self) -> &A {
        &self.inner
    }

    fn check_joints(&self, what: &str, q: &Joints) -> Result<(), ArmError> {
        for (j, angle) in q.iter().enumerate() {
            let (lo, hi) = (self.limits.lower_rad[j], self.limits.upper_rad[j]);
            if !(lo..=hi).contains(angle) {
                return Err(refused(format!(
                    "{what}: joint {j} at {angle:.4} rad outside its limits [{lo:.4}, {hi:.4}] rad"
                )));
            }
        }
        Ok(())
    }
}

impl<A: Arm> Arm for JointLimitGuard<A> {
    fn state(&self) -> Result<RobotState, ArmError> {
        self.inner.state()
    }

    fn move_j(&self, target_q: Joints, params: MotionParams) -> Result<MotionHandle, ArmError> {
        finite_or_refuse("moveJ target", &target_q)?;
        self.check_joints("moveJ target", &target_q)?;
        self.inner.move_j(target_q, params)
    }

    fn move_l(&self, target_pose: PoseVector, params: MotionParams) -> Result<MotionHandle, ArmError> {
        finite_or_refuse("moveL target", &target_pose)?;
        let state = self.inner.state()?;
        let kinematics = *lock(&self.kinematics);
        let limited = UrKinematics::with_limits(*kinematics.dh(), self.limits)
            .map_err(|e| refused(format!("joint limit guard: {e}")))?
            .with_tcp(*kinematics.flange_from_tcp());
        let start = limited.forward_tcp(&state.actual_q);
        let target = pose_vector_to_isometry(&target_pose);
        let mut q = state.actual_q;
        for (i, sample) in straight_path(&start, &target, self.path_step_m)
            .iter()
            .enumerate()
        {
            let next = limited.inverse_tcp(sample, &q).map_err(|e| {
                refused(format!(
                    "moveL path sample {i}: no solution within the joint limits: {e}"
                ))
            })?;
            // The controller follows the path continuously: a sign change of sin θ5 (wrist) or
            // sin θ3 (elbow) between samples crosses a singularity, a jump is a branch change.
            if i > 0 {
                for (joint, name) in [(4, "wrist"), (2, "elbow")] {
                    if next[joint].sin() * q[joint].sin() <= 0.0 {
                        return Err(refused(format!(
                            "moveL path sample {i}: the path crosses the {name} singularity \
                             (joint {joint} from {:.4} to {:.4} rad)",
                            q[joint], next[joint]
                        )));
                    }
                }
                let jump = (0..6).map(|j| (next[j] - q[j]).abs()).fold(0.0, f64::max);
                if jump > 0.5 {
                    return Err(refused(format!(
                        "moveL path sample {i}: joints would jump {jump:.3} rad (a singularity or a limit on the way)"
                    )));
                }
            }
            q = next;
        }
        self.inner.move_l(target_pose, params)
    }

    fn stop(&self, deceleration: f64) -> Result<(), ArmError> {
        self.inner.stop(deceleration)
    }

    fn set_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError> {
        self.inner.set_digital_out(pin, on)
    }

    fn set_tool_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError> {
        self.inner.set_tool_digital_out(pin, on)
    }

    fn set_tcp(&self, tcp_from_flange: PoseVector) -> Result<(), ArmError> {
        self.inner.set_tcp(tcp_from_flange)?;
        let mut kinematics = lock(&self.kinematics);
        *kinematics = kinematics.with_tcp(pose_vector_to_isometry(&tcp_from_flange));
        Ok(())
    }

    fn set_payload(&self, mass_kg: f64, cog_m: [f64; 3]) -> Result<(), ArmError> {
        self.inner.set_payload(mass_kg, cog_m)
    }
}

/// An axis-aligned box in the robot base frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceBox {
    /// Lower corner `[x, y, z]`, base frame, metres.
    pub min_m: [f64; 3],
    /// Upper corner `[x, y, z]`, base frame, metres.
    pub max_m: [f64; 3],
}

impl WorkspaceBox {
    /// True when the point is inside (boundary included).
    pub fn contains(&self, point_in_base: &Point3<f64>) -> bool {
        (0..3).all(|i| point_in_base[i] >= self.min_m[i] && point_in_base[i] <= self.max_m[i])
    }
}

/// Keeps the TCP inside a box in the base frame. See the [module docs](self).
#[derive(Debug)]
pub struct WorkspaceGuard<A> {
    inner: A,
    // The TCP offset changes with `set_tcp`; short sections, no await.
    kinematics: Mutex<UrKinematics>,
    workspace: WorkspaceBox,
    path_step_m: f64,
    path_step_rad: f64,
}

impl<A: Arm> WorkspaceGuard<A> {
    /// Guards `inner` with `workspace`; moveJ targets go through `kinematics` (whose TCP offset
    /// follows `set_tcp`); paths are sampled `path_step_m` (moveL) and `path_step_rad` (moveJ)
    /// apart.
    pub fn new(
        inner: A,
        kinematics: UrKinematics,
        workspace: WorkspaceBox,
        path_step_m: f64,
        path_step_rad: f64,
    ) -> Self {
        Self {
            inner,
            kinematics: Mutex::new(kinematics),
            workspace,
            path_step_m,
            path_step_rad,
        }
    }

    /// The wrapped arm.
    pub fn inner(&self) -> &A {
        &self.inner
    }

    fn check_point(&self, what: &str, pose: &Isometry3<f64>) -> Result<(), ArmError> {
        let p = Point3::from(pose.translation.vector);
        if self.workspace.contains(&p) {
            Ok(())
        } else {
            Err(refused(format!(
                "{what}: TCP at [{:.4}, {:.4}, {:.4}] m is outside the workspace box {:?}..{:?} m (base frame)",
                p.x, p.y, p.z, self.workspace.min_m, self.workspace.max_m
            )))
        }
    }
}

impl<A: Arm> Arm for WorkspaceGuard<A> {
    fn state(&self) -> Result<RobotState, ArmError> {
        self.inner.state()
    }

    fn move_j(&self, target_q: Joints, params: MotionParams) -> Result<MotionHandle, ArmError> {
        finite_or_refuse("moveJ target", &target_q)?;
        let kinematics = *lock(&self.kinematics);
        self.check_point("moveJ target", &kinematics.forward_tcp(&target_q))?;
        let state = self.inner.state()?;
        for (i, q) in joint_path(&state.actual_q, &target_q, self.path_step_rad)
            .iter()
            .enumerate()
        {
            self.check_point(&format!("moveJ path sample {i}"), &kinematics.forward_tcp(q))?;
        }
        self.inner.move_j(target_q, params)
    }

    fn move_l(&self, target_pose: PoseVector, params: MotionParams) -> Result<MotionHandle, ArmError> {
        finite_or_refuse("moveL target", &target_pose)?;
        let target = pose_vector_to_isometry(&target_pose);
        self.check_point("moveL target", &target)?;
        let state = self.inner.state()?;
        let start = pose_vector_to_isometry(&state.actual_tcp_pose);
        for (i, sample) in straight_path(&start, &target, self.path_step_m)
            .iter()
            .enumerate()
        {
            self.check_point(&format!("moveL path sample {i}"), sample)?;
        }
        self.inner.move_l(target_pose, params)
    }

    fn stop(&self, deceleration: f64) -> Result<(), ArmError> {
        self.inner.stop(deceleration)
    }

    fn set_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError> {
        self.inner.set_digital_out(pin, on)
    }

    fn set_tool_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError> {
        self.inner.set_tool_digital_out(pin, on)
    }

    fn set_tcp(&self, tcp_from_flange: PoseVector) -> Result<(), ArmError> {
        self.inner.set_tcp(tcp_from_flange)?;
        let mut kinematics = lock(&self.kinematics);
        *kinematics = kinematics.with_tcp(pose_vector_to_isometry(&tcp_from_flange));
        Ok(())
    }

    fn set_payload(&self, mass_kg: f64, cog_m: [f64; 3]) -> Result<(), ArmError> {
        self.inner.set_payload(mass_kg, cog_m)
    }
}

/// Every safety limit of the cell, as written in the config file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// The TCP's allowed box in the base frame.
    pub workspace: WorkspaceBox,
    /// Speed and acceleration caps.
    pub speed: SpeedLimits,
    /// Joint limits, radians.
    pub joint_limits: JointLimits,
    /// Oldest robot state a motion may start on, seconds.
    pub max_state_age_s: f64,
    /// Distance between checked samples of a moveL path, metres.
    pub path_step_m: f64,
    /// Largest joint step between checked samples of a moveJ path, radians.
    pub path_step_rad: f64,
}

/// The stack [`SafetyConfig::wrap`] builds: state guard outermost, then speed caps, joint
/// limits, workspace, then the arm.
pub type SafeArm<A> = StateGuard<SpeedLimiter<JointLimitGuard<WorkspaceGuard<A>>>>;

impl SafetyConfig {
    /// Every invalid key, one [`ArmError::Config`] each, keys as written in the file.
    pub fn problems(&self) -> Vec<ArmError> {
        let mut problems = Vec::new();
        let mut bad = |key: String, reason: String| problems.push(ArmError::Config { key, reason });
        for i in 0..3 {
            let axis = ["x", "y", "z"][i];
            let (lo, hi) = (self.workspace.min_m[i], self.workspace.max_m[i]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                bad(
                    format!("workspace.min_m[{i}]"),
                    format!("{axis}: min {lo} m must be finite and below max {hi} m"),
                );
            }
        }
        let positive = [
            ("speed.max_joint_speed_rad_s", self.speed.max_joint_speed_rad_s),
            (
                "speed.max_joint_acceleration_rad_s2",
                self.speed.max_joint_acceleration_rad_s2,
            ),
            ("speed.max_tcp_speed_m_s", self.speed.max_tcp_speed_m_s),
            (
                "speed.max_tcp_acceleration_m_s2",
                self.speed.max_tcp_acceleration_m_s2,
            ),
            ("max_state_age_s", self.max_state_age_s),
            ("path_step_m", self.path_step_m),
            ("path_step_rad", self.path_step_rad),
        ];
        for (key, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                bad(key.into(), format!("{value} must be finite and positive"));
            }
        }
        if !(self.speed.max_blend_m.is_finite() && self.speed.max_blend_m >= 0.0) {
            bad(
                "speed.max_blend_m".into(),
                format!("{} must be finite and not negative", self.speed.max_blend_m),
            );
        }
        for problem in self.joint_limits.problems() {
            if let crate::kinematics::IkError::InvalidLimits { joint, .. } = problem {
                bad(format!("joint_limits.lower_rad[{joint}]"), problem.to_string());
            }
        }
        problems
    }

    /// Wraps `arm` in the full stack ([`SafeArm`]) after validating; errors with the first
    /// problem [`SafetyConfig::problems`] finds. `kinematics` is the arm's model (with its TCP
    /// offset); `clock` the one robot states are stamped with.
    pub fn wrap<A: Arm + 'static>(
        &self,
        arm: A,
        kinematics: UrKinematics,
        clock: Arc<dyn Clock>,
    ) -> Result<SafeArm<A>, ArmError> {
        if let Some(problem) = self.problems().into_iter().next() {
            return Err(problem);
        }
        let workspace = WorkspaceGuard::new(
            arm,
            kinematics,
            self.workspace,
            self.path_step_m,
            self.path_step_rad,
        );
        let joints = JointLimitGuard::new(workspace, kinematics, self.joint_limits, self.path_step_m);
        let speed = SpeedLimiter::new(joints, self.speed);
        Ok(StateGuard::new(
            speed,
            clock,
            Duration::from_secs_f64(self.max_state_age_s),
        ))
    }
}
