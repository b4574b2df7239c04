//! [`RtdeArm`]: the [`Arm`] over pickcell's control program.
//!
//! One RTDE connection carries the robot state out and the command registers in; a commander
//! task owns the registers, sends the heartbeat every `heartbeat_period`, hands the program one
//! command at a time (the next only after the program acknowledged the last), and watches the
//! output stream to resolve each motion's handle: done when the program reports the motion's
//! sequence number done; [`ArmError::ProtectiveStop`], [`ArmError::EmergencyStop`],
//! [`ArmError::ProgramStopped`], [`ArmError::Stopped`] (superseded by a later motion or a stop)
//! or [`ArmError::Timeout`] otherwise. The program itself stops the arm when the heartbeat
//! stops changing for `watchdog_s`, so a dead daemon leaves a still arm.
//!
//! [`Arm::stop`] jumps the queue: queued motions resolve as stopped and the stop goes out at
//! once, even over a command the program has not taken yet.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

use super::registers::{self as reg, Command, RegisterMap, Status};
use super::{ScriptParams, render_script};
use crate::arm::{
    Arm, ArmError, Joints, MotionCompleter, MotionDone, MotionHandle, MotionParams, PoseVector, RobotMode,
    RobotState, SafetyMode,
};
use crate::error::UrError;
use crate::rtde::{LinkStatus, OutputData, RtdeClient, RtdeClientConfig, Value};

/// What [`RtdeArm`] needs.
#[derive(Debug, Clone)]
pub struct RtdeArmConfig {
    /// Controller host (an IP or name).
    pub host: String,
    /// RTDE port (30004).
    pub rtde_port: u16,
    /// Script port the program is sent to (30002 secondary; 30003 real-time also works).
    pub script_port: u16,
    /// Register bases of the program.
    pub registers: RegisterMap,
    /// Output frequency; `None` takes the controller's rate.
    pub frequency_hz: Option<f64>,
    /// The program stops the arm when the heartbeat has not changed for this long, seconds.
    pub watchdog_s: f64,
    /// Joint deceleration of that stop, rad/s².
    pub watchdog_decel_rad_s2: f64,
    /// How often the heartbeat changes.
    pub heartbeat_period: Duration,
    /// TCP connect limit.
    pub connect_timeout: Duration,
    /// RTDE handshake reply limit.
    pub reply_timeout: Duration,
    /// The longest a motion may take before its handle gives [`ArmError::Timeout`].
    pub motion_timeout: Duration,
    /// How long to wait for the program to run after sending it.
    pub program_start_timeout: Duration,
    /// The state is stale after this many output periods without a package.
    pub stale_periods: u32,
}

impl RtdeArmConfig {
    /// The defaults for a controller at `host`: standard ports, registers 24+, watchdog 0.5 s,
    /// heartbeat every 20 ms, stale after 100 periods (0.2 s at 500 Hz).
    pub fn new(host: impl Into<String>) -> Self {
        Self {
            host: host.into(),
            rtde_port: 30004,
            script_port: 30002,
            registers: RegisterMap::default(),
            frequency_hz: None,
            watchdog_s: 0.5,
            watchdog_decel_rad_s2: 3.0,
            heartbeat_period: Duration::from_millis(20),
            connect_timeout: Duration::from_secs(2),
            reply_timeout: Duration::from_secs(2),
            motion_timeout: Duration::from_secs(120),
            program_start_timeout: Duration::from_secs(5),
            stale_periods: 100,
        }
    }

    fn params(&self) -> ScriptParams {
        ScriptParams {
            registers: self.registers,
            watchdog_s: self.watchdog_s,
            watchdog_decel_rad_s2: self.watchdog_decel_rad_s2,
        }
    }
}

/// The state fields RtdeArm reads.
const STATE_FIELDS: [&str; 11] = [
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "robot_mode",
    "safety_mode",
    "safety_status_bits",
    "runtime_state",
    "actual_digital_output_bits",
    "actual_digital_input_bits",
];

const PROTECTIVE_STOP_BIT: i64 = 1 << 2;
const EMERGENCY_STOP_BIT: i64 = 1 << 7;
const RUNTIME_PLAYING: i64 = 2;

#[derive(Debug)]
enum Request {
    Command {
        cmd: Command,
        ints: [i32; 2],
        doubles: [f64; 9],
        completer: Option<MotionCompleter>,
    },
    Stop {
        linear: bool,
        decel: f64,
    },
}

/// The [`Arm`] over RTDE and pickcell's control program. Dropping it stops the commander; the
/// program then stops the arm by its watchdog.
#[derive(Debug)]
pub struct RtdeArm {
    cfg: RtdeArmConfig,
    client: Arc<RtdeClient>,
    requests: mpsc::Sender<Request>,
    epoch: Instant,
    commander: JoinHandle<()>,
    /// The script socket stays open: closing it right after writing may leave the program unstarted.
    script: tokio::sync::Mutex<Option<TcpStream>>,
    last_linear: std::sync::atomic::AtomicBool,
}

/// The command recipe's values: the int registers, then the doubles (see `RegisterMap::input_recipe`).
fn command_values(regs: &Regs) -> Vec<Value> {
    let mut v = vec![
        Value::Int32(regs.heartbeat),
        Value::Int32(regs.seq),
        Value::Int32(regs.cmd),
        Value::Int32(regs.ints[0]),
        Value::Int32(regs.ints[1]),
    ];
    v.extend(regs.doubles.iter().map(|d| Value::Double(*d)));
    v
}

#[derive(Debug, Clone, Copy, Default)]
struct Regs {
    heartbeat: i32,
    seq: i32,
    cmd: i32,
    ints: [i32; 2],
    doubles: [f64; 9],
}

impl RtdeArm {
    /// The clock this arm stamps [`RobotState::received_at`] with: give it to
    /// [`crate::safety::StateGuard`] (through [`crate::safety::SafetyConfig::wrap`]) so that the
    /// age of a state is measured on the same clock.
    pub fn state_clock(&self) -> crate::safety::MonotonicClock {
        crate::safety::MonotonicClock::starting_at(self.epoch)
    }

    /// Connects RTDE, sends the control program over the script port and waits until it runs.
    /// Errors when the robot is not RUNNING with safety NORMAL (power on and release the
    /// brakes first, e.g. with the dashboard), or the program does not start in time.
    pub async fn connect(cfg: RtdeArmConfig) -> Result<Self, UrError> {
        let problems = cfg.registers.problems();
        if let Some((key, msg)) = problems.first() {
            return Err(UrError::BadValue {
                what: format!("registers.{key}"),
                reason: msg.clone(),
            });
        }
        let mut outputs: Vec<String> = STATE_FIELDS.iter().map(|s| s.to_string()).collect();
        outputs.extend(cfg.registers.output_names());
        let mut rtde_cfg = RtdeClientConfig::new(
            format!("{}:{}", cfg.host, cfg.rtde_port),
            outputs,
            vec![cfg.registers.input_recipe()],
        );
        rtde_cfg.frequency_hz = cfg.frequency_hz;
        rtde_cfg.connect_timeout = cfg.connect_timeout;
        rtde_cfg.reply_timeout = cfg.reply_timeout;
        rtde_cfg.stale_periods = cfg.stale_periods;
        let client = Arc::new(RtdeClient::connect(rtde_cfg).await?);
        let regs = Regs {
            heartbeat: 1,
            ..Regs::default()
        };
        client.send_inputs(0, command_values(&regs))?;
        let (requests, rx) = mpsc::channel(256);
        let me_client = client.clone();
        let commander = Commander {
            cfg: cfg.clone(),
            client: client.clone(),
            regs,
            queue: VecDeque::new(),
            pending: Vec::new(),
            superseding_seq: None,
            rx,
        };
        let arm = Self {
            cfg,
            client: me_client,
            requests,
            epoch: Instant::now(),
            commander: tokio::spawn(commander.run()),
            script: tokio::sync::Mutex::new(None),
            last_linear: std::sync::atomic::AtomicBool::new(false),
        };
        arm.start_program().await?;
        Ok(arm)
    }

    /// The RTDE client underneath (stats, status).
    pub fn rtde(&self) -> &RtdeClient {
        &self.client
    }

    /// Sends the control program again and waits until it runs: after a watchdog stop, an
    /// emergency stop or a dashboard `stop`.
    pub async fn start_program(&self) -> Result<(), UrError> {
        let peer = format!("{}:{}", self.cfg.host, self.cfg.script_port);
        if let Some(d) = self.client.latest() {
            let mode = d
                .i64("robot_mode")
                .and_then(|c| i32::try_from(c).ok())
                .and_then(RobotMode::from_code);
            let safety = d
                .i64("safety_mode")
                .and_then(|c| i32::try_from(c).ok())
                .and_then(SafetyMode::from_code);
            if mode != Some(RobotMode::Running) || safety != Some(SafetyMode::Normal) {
                return Err(UrError::Refused {
                    peer,
                    what: format!(
                        "to start the control program: robot mode {mode:?}, safety {safety:?} (needs Running and Normal: power on and release the brakes)"
                    ),
                });
            }
        }
        let text = render_script(&self.cfg.params());
        let mut slot = self.script.lock().await;
        let mut stream = match tokio::time::timeout(self.cfg.connect_timeout, TcpStream::connect(&peer)).await
        {
            Ok(Ok(s)) => s,
            Ok(Err(source)) => return Err(UrError::Connect { peer, source }),
            Err(_) => {
                return Err(UrError::Timeout {
                    peer,
                    waiting_for: "TCP connect".into(),
                    after: self.cfg.connect_timeout,
                });
            }
        };
        let loops_name = self.cfg.registers.output_int(reg::OUT_LOOPS);
        // A program already running (an earlier session's) keeps counting until ours replaces
        // it; ours counts from 1, so a running one must be seen to restart.
        let before = self.client.latest();
        let loops_before = before
            .as_ref()
            .filter(|d| d.i64("runtime_state") == Some(RUNTIME_PLAYING))
            .and_then(|d| d.i64(&loops_name));
        stream
            .write_all(text.as_bytes())
            .await
            .map_err(|source| UrError::Io {
                peer: peer.clone(),
                source,
            })?;
        *slot = Some(stream);
        drop(slot);
        // Running means PLAYING and the loop counter moving.
        let deadline = Instant::now() + self.cfg.program_start_timeout;
        let mut watch = self.client.subscribe();
        let mut first_loops: Option<i64> = None;
        loop {
            if let Some(d) = watch.borrow_and_update().clone() {
                let playing = d.i64("runtime_state") == Some(RUNTIME_PLAYING);
                if let Some(loops) = d.i64(&loops_name).filter(|_| playing) {
                    let fresh = loops_before.is_none_or(|b| loops < b);
                    match first_loops {
                        None if fresh => first_loops = Some(loops),
                        Some(f) if loops != f => return Ok(()),
                        _ => {}
                    }
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(UrError::Timeout {
                    peer,
                    waiting_for: "the control program to run (runtime_state PLAYING, loop counter moving)"
                        .into(),
                    after: self.cfg.program_start_timeout,
                });
            }
            let _ = tokio::time::timeout(left, watch.changed()).await;
        }
    }

    fn latest_checked(&self) -> Result<Arc<OutputData>, ArmError> {
        let peer = self.client.peer().to_string();
        if let LinkStatus::Reconnecting { last_error, .. } = self.client.status() {
            return Err(ArmError::Disconnected {
                peer,
                reason: last_error,
            });
        }
        if self.client.status() == LinkStatus::Closed {
            return Err(ArmError::Disconnected {
                peer,
                reason: "the RTDE client has stopped".into(),
            });
        }
        let data = self.client.latest().ok_or_else(|| ArmError::Disconnected {
            peer,
            reason: "no robot state received yet".into(),
        })?;
        let age = data.received_at.elapsed();
        let limit = Duration::from_secs_f64(f64::from(self.cfg.stale_periods) / self.client.frequency_hz());
        if age > limit {
            return Err(ArmError::Stale { age });
        }
        Ok(data)
    }

    fn refuse_if_stopped(&self) -> Result<(), ArmError> {
        let d = self.latest_checked()?;
        let bits = d.i64("safety_status_bits").unwrap_or_default();
        if bits & EMERGENCY_STOP_BIT != 0 {
            return Err(ArmError::EmergencyStop);
        }
        if bits & PROTECTIVE_STOP_BIT != 0 {
            return Err(ArmError::ProtectiveStop);
        }
        let status = d.i64(&self.cfg.registers.output_int(reg::OUT_STATUS));
        if d.i64("runtime_state") != Some(RUNTIME_PLAYING) || status == Some(Status::WatchdogTripped as i64) {
            return Err(ArmError::ProgramStopped);
        }
        Ok(())
    }

    fn submit(&self, request: Request) -> Result<(), ArmError> {
        self.requests.try_send(request).map_err(|e| match e {
            mpsc::error::TrySendError::Full(_) => ArmError::Refused {
                reason: "256 commands queued for the controller already".into(),
            },
            mpsc::error::TrySendError::Closed(_) => ArmError::Disconnected {
                peer: self.client.peer().to_string(),
                reason: "the commander task has ended".into(),
            },
        })
    }

    fn motion(&self, cmd: Command, target: [f64; 6], params: MotionParams) -> Result<MotionHandle, ArmError> {
        let extra = [params.speed, params.acceleration, params.blend_m];
        if target.iter().chain(extra.iter()).any(|v| !v.is_finite())
            || params.speed <= 0.0
            || params.acceleration <= 0.0
            || params.blend_m < 0.0
        {
            return Err(ArmError::Refused {
                reason: format!(
                    "bad motion: target {target:?}, params {params:?} (finite, speed and acceleration > 0)"
                ),
            });
        }
        self.refuse_if_stopped()?;
        let (handle, completer) = MotionHandle::pending();
        let mut doubles = [0.0; 9];
        doubles[..6].copy_from_slice(&target);
        doubles[reg::IN_SPEED as usize] = params.speed;
        doubles[reg::IN_ACCEL as usize] = params.acceleration;
        doubles[reg::IN_BLEND as usize] = params.blend_m;
        self.last_linear
            .store(cmd == Command::MoveL, std::sync::atomic::Ordering::Relaxed);
        self.submit(Request::Command {
            cmd,
            ints: [0, 0],
            doubles,
            completer: Some(completer),
        })?;
        Ok(handle)
    }

    fn simple(&self, cmd: Command, ints: [i32; 2], vector: [f64; 6]) -> Result<(), ArmError> {
        let _ = self.latest_checked()?;
        let mut doubles = [0.0; 9];
        doubles[..6].copy_from_slice(&vector);
        self.submit(Request::Command {
            cmd,
            ints,
            doubles,
            completer: None,
        })
    }
}

impl Drop for RtdeArm {
    fn drop(&mut self) {
        self.commander.abort();
    }
}

fn robot_state(d: &OutputData, epoch: Instant) -> Result<RobotState, ArmError> {
    let missing = |name: &str| ArmError::Protocol(format!("robot state without '{name}'"));
    let code = |name: &str| -> Result<i32, ArmError> {
        d.i64(name)
            .and_then(|v| i32::try_from(v).ok())
            .ok_or_else(|| missing(name))
    };
    let v6 = |name: &str| d.vector6d(name).ok_or_else(|| missing(name));
    let robot_mode = RobotMode::from_code(code("robot_mode")?)
        .ok_or_else(|| ArmError::Protocol(format!("unknown robot_mode {:?}", d.i64("robot_mode"))))?;
    let safety_mode = SafetyMode::from_code(code("safety_mode")?)
        .ok_or_else(|| ArmError::Protocol(format!("unknown safety_mode {:?}", d.i64("safety_mode"))))?;
    let u = |name: &str| -> Result<u64, ArmError> {
        match d.get(name) {
            Some(Value::Uint64(v)) => Ok(*v),
            Some(Value::Uint32(v)) => Ok(u64::from(*v)),
            _ => Err(missing(name)),
        }
    };
    Ok(RobotState {
        controller_time: Duration::from_secs_f64(
            d.timestamp()
                .filter(|t| t.is_finite() && *t >= 0.0)
                .unwrap_or(0.0),
        ),
        received_at: d.received_at.saturating_duration_since(epoch),
        robot_mode,
        safety_mode,
        safety_status_bits: u32::try_from(u("safety_status_bits")?).unwrap_or(u32::MAX),
        runtime_state: u32::try_from(u("runtime_state")?).unwrap_or(u32::MAX),
        actual_q: v6("actual_q")?,
        actual_qd: v6("actual_qd")?,
        actual_tcp_pose: v6("actual_TCP_pose")?,
        actual_tcp_speed: v6("actual_TCP_speed")?,
        digital_output_bits: u("actual_digital_output_bits")?,
        digital_input_bits: u("actual_digital_input_bits")?,
    })
}

impl Arm for RtdeArm {
    fn state(&self) -> Result<RobotState, ArmError> {
        robot_state(self.latest_checked()?.as_ref(), self.epoch)
    }

    fn move_j(&self, target_q: Joints, params: MotionParams) -> Result<MotionHandle, ArmError> {
        self.motion(Command::MoveJ, target_q, params)
    }

    fn move_l(&self, target_pose: PoseVector, params: MotionParams) -> Result<MotionHandle, ArmError> {
        self.motion(Command::MoveL, target_pose, params)
    }

    fn stop(&self, deceleration: f64) -> Result<(), ArmError> {
        let decel = if deceleration.is_finite() && deceleration > 0.0 {
            deceleration
        } else {
            3.0
        };
        let linear = self.last_linear.load(std::sync::atomic::Ordering::Relaxed);
        self.submit(Request::Stop { linear, decel })
    }

    fn set_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError> {
        if pin > 15 {
            return Err(ArmError::Refused {
                reason: format!("digital output {pin}: standard 0-7, configurable 8-15"),
            });
        }
        self.simple(Command::SetDigitalOut, [i32::from(pin), i32::from(on)], [0.0; 6])
    }

    fn set_tool_digital_out(&self, pin: u8, on: bool) -> Result<(), ArmError> {
        if pin > 1 {
            return Err(ArmError::Refused {
                reason: format!("tool digital output {pin}: 0-1"),
            });
        }
        self.simple(
            Command::SetToolDigitalOut,
            [i32::from(pin), i32::from(on)],
            [0.0; 6],
        )
    }

    fn set_tcp(&self, tcp_from_flange: PoseVector) -> Result<(), ArmError> {
        if tcp_from_flange.iter().any(|v| !v.is_finite()) {
            return Err(ArmError::Refused {
                reason: format!("TCP offset {tcp_from_flange:?} is not finite"),
            });
        }
        self.simple(Command::SetTcp, [0, 0], tcp_from_flange)
    }

    fn set_payload(&self, mass_kg: f64, cog_m: [f64; 3]) -> Result<(), ArmError> {
        if !mass_kg.is_finite() || mass_kg < 0.0 || cog_m.iter().any(|v| !v.is_finite()) {
            return Err(ArmError::Refused {
                reason: format!("payload {mass_kg} kg at {cog_m:?}"),
            });
        }
        self.simple(
            Command::SetPayload,
            [0, 0],
            [mass_kg, cog_m[0], cog_m[1], cog_m[2], 0.0, 0.0],
        )
    }
}

#[derive(Debug)]
struct Pending {
    seq: i32,
    completer: MotionCompleter,
    deadline: Instant,
}

struct Commander {
    cfg: RtdeArmConfig,
    client: Arc<RtdeClient>,
    regs: Regs,
    queue: VecDeque<Request>,
    pending: Vec<Pending>,
    /// The newest motion or stop sent: once taken, every older motion is superseded.
    superseding_seq: Option<i32>,
    rx: mpsc::Receiver<Request>,
}

/// `a` is at or after `b` in wrapping sequence order.
fn seq_reached(a: i64, b: i32) -> bool {
    (a as i32).wrapping_sub(b) >= 0
}

impl Commander {
    async fn run(mut self) {
        let mut heartbeat = tokio::time::interval(self.cfg.heartbeat_period);
        heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut outputs = self.client.subscribe();
        loop {
            tokio::select! {
                _ = heartbeat.tick() => {
                    self.regs.heartbeat = self.regs.heartbeat.wrapping_add(1);
                    self.send();
                    self.check_deadlines();
                }
                r = self.rx.recv() => match r {
                    None => return,
                    Some(Request::Stop { linear, decel }) => {
                        for queued in self.queue.drain(..) {
                            if let Request::Command { completer: Some(c), .. } = queued {
                                c.complete(Err(ArmError::Stopped));
                            }
                        }
                        let cmd = if linear { Command::StopL } else { Command::StopJ };
                        let mut doubles = [0.0; 9];
                        doubles[0] = decel;
                        self.dispatch(cmd, [0, 0], doubles, None);
                    }
                    Some(other) => {
                        self.queue.push_back(other);
                        self.try_dispatch();
                    }
                },
                changed = outputs.changed() => {
                    if changed.is_err() {
                        self.fail_all(|| ArmError::Disconnected { peer: "RTDE".into(), reason: "the RTDE client ended".into() });
                        return;
                    }
                    let latest = outputs.borrow_and_update().clone();
                    if let Some(d) = latest {
                        self.observe(&d);
                        self.try_dispatch();
                    }
                }
            }
        }
    }

    fn send(&self) {
        if let Err(e) = self.client.send_inputs(0, command_values(&self.regs)) {
            tracing::warn!(error = %e, "could not queue the command registers");
        }
    }

    fn acked(&self) -> Option<i64> {
        self.client
            .latest()
            .and_then(|d| d.i64(&self.cfg.registers.output_int(reg::OUT_ACK)))
    }

    fn try_dispatch(&mut self) {
        if self.queue.is_empty() || self.acked().is_none_or(|a| a as i32 != self.regs.seq) {
            return;
        }
        if let Some(Request::Command {
            cmd,
            ints,
            doubles,
            completer,
        }) = self.queue.pop_front()
        {
            self.dispatch(cmd, ints, doubles, completer);
        }
    }

    fn dispatch(
        &mut self,
        cmd: Command,
        ints: [i32; 2],
        doubles: [f64; 9],
        completer: Option<MotionCompleter>,
    ) {
        self.regs.seq = self.regs.seq.wrapping_add(1);
        self.regs.cmd = cmd as i32;
        self.regs.ints = ints;
        self.regs.doubles = doubles;
        if matches!(
            cmd,
            Command::MoveJ | Command::MoveL | Command::StopJ | Command::StopL
        ) {
            self.superseding_seq = Some(self.regs.seq);
        }
        if let Some(completer) = completer {
            self.pending.push(Pending {
                seq: self.regs.seq,
                completer,
                deadline: Instant::now() + self.cfg.motion_timeout,
            });
        }
        self.send();
    }

    fn fail_all(&mut self, err: impl Fn() -> ArmError) {
        for p in self.pending.drain(..) {
            p.completer.complete(Err(err()));
        }
        for queued in self.queue.drain(..) {
            if let Request::Command {
                completer: Some(c), ..
            } = queued
            {
                c.complete(Err(err()));
            }
        }
    }

    fn check_deadlines(&mut self) {
        let now = Instant::now();
        let timeout = self.cfg.motion_timeout;
        let (late, keep): (Vec<_>, Vec<_>) = self.pending.drain(..).partition(|p| now >= p.deadline);
        self.pending = keep;
        for p in late {
            p.completer.complete(Err(ArmError::Timeout { after: timeout }));
        }
    }

    fn observe(&mut self, d: &OutputData) {
        let r = &self.cfg.registers;
        let bits = d.i64("safety_status_bits").unwrap_or_default();
        let status = d.i64(&r.output_int(reg::OUT_STATUS));
        if bits & EMERGENCY_STOP_BIT != 0 {
            self.fail_all(|| ArmError::EmergencyStop);
            return;
        }
        if bits & PROTECTIVE_STOP_BIT != 0 {
            self.fail_all(|| ArmError::ProtectiveStop);
            return;
        }
        if d.i64("runtime_state") != Some(RUNTIME_PLAYING) || status == Some(Status::WatchdogTripped as i64) {
            if !self.pending.is_empty() || !self.queue.is_empty() {
                self.fail_all(|| ArmError::ProgramStopped);
            }
            return;
        }
        let (Some(ack), Some(done)) = (
            d.i64(&r.output_int(reg::OUT_ACK)),
            d.i64(&r.output_int(reg::OUT_DONE)),
        ) else {
            return;
        };
        let superseding = self.superseding_seq.filter(|s| seq_reached(ack, *s));
        let final_q = d.vector6d("actual_q").unwrap_or_default();
        let final_tcp_pose = d.vector6d("actual_TCP_pose").unwrap_or_default();
        let mut keep = Vec::with_capacity(self.pending.len());
        for p in self.pending.drain(..) {
            if done as i32 == p.seq {
                p.completer.complete(Ok(MotionDone {
                    final_q,
                    final_tcp_pose,
                }));
            } else if seq_reached(done, p.seq)
                || superseding.is_some_and(|s| s != p.seq && seq_reached(i64::from(s), p.seq))
            {
                p.completer.complete(Err(ArmError::Stopped));
            } else {
                keep.push(p);
            }
        }
        self.pending = keep;
    }
}
