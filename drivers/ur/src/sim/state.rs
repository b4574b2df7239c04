//! The simulated controller's state and what one 500 Hz tick does to it: robot and safety
//! modes, program state, registers and I/O, the joints moving under the running program, and
//! the emulation of the two control programs the simulator recognises (pickcell's and SDU
//! ur_rtde's). Everything here is plain data and functions; the servers in the sibling modules
//! lock it for short sections.

use nalgebra::Isometry3;

use super::motion::{Motion, PathKind, Step};
use crate::arm::{Joints, PoseVector, RobotMode, SafetyMode};
use crate::control::registers::{self as reg, Command, Status};
use crate::control::{self, ScriptParams};
use crate::kinematics::{
    self, DhParams, IkError, UrKinematics, isometry_to_pose_vector as isometry_to_pose,
    pose_vector_to_isometry as pose_to_isometry,
};
use crate::rtde::codec::{Value, ValueType};

/// Program state as `runtime_state` reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Runtime {
    /// 1 STOPPED.
    Stopped,
    /// 2 PLAYING.
    Playing,
    /// 4 PAUSED.
    Paused,
}

impl Runtime {
    /// RTDE's `runtime_state` code.
    pub fn code(self) -> u32 {
        match self {
            Self::Stopped => 1,
            Self::Playing => 2,
            Self::Paused => 4,
        }
    }
}

/// The running (or last) program.
#[derive(Debug, Clone, PartialEq)]
pub enum Program {
    /// None loaded or sent.
    None,
    /// A `.urp` loaded through the dashboard (it holds the arm still).
    Urp(String),
    /// pickcell's control program.
    Pickcell(PickcellProgram),
    /// SDU ur_rtde's `rtde_control` script.
    UrRtde(UrRtdeProgram),
    /// A script the simulator does not interpret: it is accepted, runs for one tick and stops.
    Other(String),
}

/// pickcell's control program, emulated register for register.
#[derive(Debug, Clone, PartialEq)]
pub struct PickcellProgram {
    /// Its parameters as read from the script.
    pub params: ScriptParams,
    hb_last: i32,
    hb_still_s: f64,
    seq_last: i32,
    loops: i32,
    /// Sequence number of the motion or stop under way.
    active_seq: Option<i32>,
    started: bool,
}

/// SDU ur_rtde's control script, emulated per its register handshake.
#[derive(Debug, Clone, PartialEq)]
pub struct UrRtdeProgram {
    /// Register offset (0, or 24 for the upper range).
    pub offset: usize,
    executing: bool,
    pending_move: bool,
}

/// A box in the base frame (metres): entering it triggers a protective stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    /// Minimum corner.
    pub min_m: [f64; 3],
    /// Maximum corner.
    pub max_m: [f64; 3],
}

impl Region {
    /// Whether a point is inside.
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|i| p[i] >= self.min_m[i] && p[i] <= self.max_m[i])
    }
}

/// Every number the controller reports, as of one tick.
#[derive(Debug, Clone)]
pub struct SimState {
    /// Controller time, s.
    pub time_s: f64,
    /// Tick counter.
    pub tick: u64,
    /// Tick period, s.
    pub dt: f64,
    /// DH model.
    pub dh: DhParams,
    /// Kinematics of the same model (IK for linear moves).
    pub kin: UrKinematics,
    /// Robot mode.
    pub robot_mode: RobotMode,
    /// When the robot reaches IDLE after `power on`.
    pub booted_at_s: Option<f64>,
    /// Safety mode.
    pub safety_mode: SafetyMode,
    /// When the protective stop happened (for the 5 s unlock rule).
    pub protective_stop_at_s: Option<f64>,
    /// Remote control (true) or Local (false).
    pub remote_control: bool,
    /// Program state.
    pub runtime: Runtime,
    /// The program.
    pub program: Program,
    /// Loaded `.urp` path.
    pub loaded_urp: Option<String>,
    /// Actual joints.
    pub q: Joints,
    /// Joint speeds.
    pub qd: Joints,
    /// Target joints.
    pub target_q: Joints,
    /// The motion under way.
    pub motion: Option<Motion>,
    /// A move waiting for a stop to finish (a new move while moving).
    pub queued: Option<Motion>,
    /// TCP offset from the flange.
    pub tcp_offset: PoseVector,
    /// Payload mass, kg.
    pub payload_kg: f64,
    /// Payload centre of gravity, m.
    pub payload_cog_m: [f64; 3],
    /// Standard digital outputs 0-7.
    pub standard_do: u8,
    /// Configurable digital outputs 0-7.
    pub configurable_do: u8,
    /// Tool digital outputs 0-1.
    pub tool_do: u8,
    /// Digital inputs (standard 0-7, configurable 8-15, tool 16-17).
    pub digital_in: u64,
    /// Speed slider fraction.
    pub speed_fraction: f64,
    /// Analog outputs.
    pub analog_out: [f64; 2],
    /// Input int registers.
    pub in_int: [i32; 48],
    /// Input double registers.
    pub in_double: [f64; 48],
    /// Input bit registers 0-63 and 64-127.
    pub in_bits: [u64; 2],
    /// Output int registers.
    pub out_int: [i32; 48],
    /// Output double registers.
    pub out_double: [f64; 48],
    /// Output bit registers.
    pub out_bits: [u64; 2],
    /// External force/torque input.
    pub external_wrench: [f64; 6],
    /// Protective stop when the TCP enters this box.
    pub stop_region: Option<Region>,
    /// Max joint speed, rad/s.
    pub max_joint_speed: f64,
    /// Max joint acceleration, rad/s².
    pub max_joint_accel: f64,
    /// Max TCP speed, m/s.
    pub max_tcp_speed: f64,
    /// Max TCP acceleration, m/s².
    pub max_tcp_accel: f64,
    /// Log lines of this tick, moved to the controller's log by the tick loop.
    pub messages: Vec<String>,
    /// Controller time when the last motion started (for latency measurement).
    pub motion_started_at_s: Option<f64>,
    /// Faults scheduled through the handle, taken by the tick.
    pub scheduled: Vec<super::ScheduledFault>,
}

impl SimState {
    /// A controller at rest at `q`, in `robot_mode`.
    pub fn new(dh: DhParams, q: Joints, robot_mode: RobotMode, rate_hz: f64) -> Result<Self, IkError> {
        Ok(Self {
            time_s: 0.0,
            tick: 0,
            dt: 1.0 / rate_hz,
            dh,
            kin: UrKinematics::new(dh)?,
            robot_mode,
            booted_at_s: None,
            safety_mode: SafetyMode::Normal,
            protective_stop_at_s: None,
            remote_control: true,
            runtime: Runtime::Stopped,
            program: Program::None,
            loaded_urp: None,
            q,
            qd: [0.0; 6],
            target_q: q,
            motion: None,
            queued: None,
            tcp_offset: [0.0; 6],
            payload_kg: 0.0,
            payload_cog_m: [0.0; 3],
            standard_do: 0,
            configurable_do: 0,
            tool_do: 0,
            digital_in: 0,
            speed_fraction: 1.0,
            analog_out: [0.0; 2],
            in_int: [0; 48],
            in_double: [0.0; 48],
            in_bits: [0; 2],
            out_int: [0; 48],
            out_double: [0.0; 48],
            out_bits: [0; 2],
            external_wrench: [0.0; 6],
            stop_region: None,
            max_joint_speed: std::f64::consts::PI,
            max_joint_accel: 40.0,
            max_tcp_speed: 3.0,
            max_tcp_accel: 15.0,
            messages: Vec::new(),
            motion_started_at_s: None,
            scheduled: Vec::new(),
        })
    }

    /// The flange pose from FK of the actual joints.
    pub fn flange_pose(&self) -> Isometry3<f64> {
        kinematics::forward(&self.dh, &self.q)
    }

    /// The TCP pose: FK of the actual joints, then the TCP offset.
    pub fn tcp_pose(&self) -> PoseVector {
        isometry_to_pose(&(self.flange_pose() * pose_to_isometry(&self.tcp_offset)))
    }

    /// `safety_status_bits`.
    pub fn safety_status_bits(&self) -> u32 {
        let mut bits = 0u32;
        match self.safety_mode {
            SafetyMode::Normal => bits |= 1,
            SafetyMode::Reduced => bits |= 1 << 1,
            SafetyMode::ProtectiveStop => bits |= (1 << 2) | (1 << 10),
            SafetyMode::Recovery => bits |= 1 << 3,
            SafetyMode::SafeguardStop => bits |= (1 << 4) | (1 << 10),
            SafetyMode::SystemEmergencyStop => bits |= (1 << 5) | (1 << 7) | (1 << 10),
            SafetyMode::RobotEmergencyStop => bits |= (1 << 6) | (1 << 7) | (1 << 10),
            SafetyMode::Violation => bits |= 1 << 8,
            SafetyMode::Fault => bits |= 1 << 9,
            _ => bits |= 1 << 10,
        }
        bits
    }

    /// `robot_status_bits`: bit 0 power on, bit 1 program running.
    pub fn robot_status_bits(&self) -> u32 {
        let powered = !matches!(
            self.robot_mode,
            RobotMode::PowerOff | RobotMode::Disconnected | RobotMode::NoController | RobotMode::Booting
        );
        u32::from(powered) | (u32::from(self.runtime == Runtime::Playing) << 1)
    }

    /// `actual_digital_output_bits`: standard 0-7, configurable 8-15, tool 16-17.
    pub fn digital_output_bits(&self) -> u64 {
        u64::from(self.standard_do) | (u64::from(self.configurable_do) << 8) | (u64::from(self.tool_do) << 16)
    }

    fn can_move(&self) -> bool {
        self.robot_mode == RobotMode::Running
            && matches!(self.safety_mode, SafetyMode::Normal | SafetyMode::Reduced)
    }

    pub(crate) fn log(&mut self, text: String) {
        tracing::info!(sim_time_s = self.time_s, "{text}");
        if self.messages.len() < 256 {
            self.messages.push(text);
        }
    }

    /// Starts a joint move (limits clamped to the arm's).
    pub fn start_move_j(&mut self, target: Joints, speed: f64, accel: f64) {
        let m = Motion::joint(
            self.q,
            target,
            speed.min(self.max_joint_speed),
            accel.min(self.max_joint_accel),
        );
        self.begin(m);
    }

    /// Starts a linear TCP move to a TCP pose. A target without IK ends the program, as a
    /// runtime exception does on a controller.
    pub fn start_move_l(&mut self, target_tcp: PoseVector, speed: f64, accel: f64) {
        let from = pose_to_isometry(&self.tcp_pose());
        let flange = pose_to_isometry(&target_tcp) * pose_to_isometry(&self.tcp_offset).inverse();
        if let Err(e) = self.kin.inverse(&flange, &self.q) {
            // A controller checks the target first: a runtime exception ends the program.
            self.log(format!(
                "runtime exception: movel target has no inverse kinematics: {e}"
            ));
            self.stop_program("runtime exception in movel");
            return;
        }
        let m = Motion::linear(
            from,
            pose_to_isometry(&target_tcp),
            speed.min(self.max_tcp_speed),
            accel.min(self.max_tcp_accel),
        );
        self.begin(m);
    }

    fn begin(&mut self, m: Motion) {
        if let Some(current) = self.motion.as_mut() {
            // A new move while moving: brake the current one, then go.
            current.stop(m.a_max);
            self.queued = Some(m);
        } else {
            self.motion = Some(m);
            self.motion_started_at_s = Some(self.time_s);
        }
    }

    /// Stops the motion with a deceleration (rad/s² for joint moves, m/s² for linear ones).
    pub fn stop_motion(&mut self, decel: f64) {
        self.queued = None;
        if let Some(m) = self.motion.as_mut() {
            m.stop(decel);
        }
    }

    fn halt_motion_now(&mut self) {
        self.motion = None;
        self.queued = None;
        self.qd = [0.0; 6];
        self.target_q = self.q;
    }

    /// A protective stop: motion halts, the program keeps its state.
    pub fn protective_stop(&mut self, why: &str) {
        if self.safety_mode == SafetyMode::ProtectiveStop {
            return;
        }
        self.safety_mode = SafetyMode::ProtectiveStop;
        self.protective_stop_at_s = Some(self.time_s);
        self.halt_motion_now();
        self.log(format!("protective stop: {why}"));
    }

    /// An emergency stop: motion halts, the program stops, the arm powers off.
    pub fn emergency_stop(&mut self) {
        self.safety_mode = SafetyMode::RobotEmergencyStop;
        self.halt_motion_now();
        self.stop_program("emergency stop");
        self.robot_mode = RobotMode::PowerOff;
        self.booted_at_s = None;
    }

    /// Releases the emergency-stop button: safety normal, the arm stays powered off.
    pub fn release_emergency_stop(&mut self) {
        if self.safety_mode.is_emergency_stop() {
            self.safety_mode = SafetyMode::Normal;
            self.log("emergency stop released".into());
        }
    }

    /// Stops the program (dashboard `stop`, STOP_SCRIPT, a watchdog halt).
    pub fn stop_program(&mut self, why: &str) {
        if self.runtime != Runtime::Stopped {
            self.log(format!("program stopped: {why}"));
        }
        self.runtime = Runtime::Stopped;
        if let Some(m) = self.motion.as_mut() {
            m.stop(m.a_max.max(2.0));
        }
        self.queued = None;
        if let Program::UrRtde(p) = &mut self.program {
            p.executing = false;
            p.pending_move = false;
        }
    }

    /// A program text received on a script port.
    pub fn run_script(&mut self, text: &str) {
        let first = text.trim_start().lines().next().unwrap_or_default().trim();
        if !self.can_move() {
            self.log(format!(
                "script '{first}' refused: robot is {:?}, safety {:?}",
                self.robot_mode, self.safety_mode
            ));
            return;
        }
        self.halt_motion_now();
        if let Some(params) = control::parse_script(text) {
            self.program = Program::Pickcell(PickcellProgram {
                params,
                hb_last: 0,
                hb_still_s: 0.0,
                seq_last: 0,
                loops: 0,
                active_seq: None,
                started: false,
            });
        } else if first.starts_with("def rtde_control():") {
            let upper =
                text.contains("input_integer_register(24)") && !text.contains("input_integer_register(0)");
            self.program = Program::UrRtde(UrRtdeProgram {
                offset: if upper { 24 } else { 0 },
                executing: false,
                pending_move: false,
            });
            self.out_int = [0; 48];
        } else {
            self.program = Program::Other(first.to_string());
        }
        self.runtime = Runtime::Playing;
        self.log(format!("program started: {first}"));
    }

    /// One controller cycle.
    pub fn tick(&mut self) {
        self.tick += 1;
        self.time_s = self.tick as f64 * self.dt;
        if self.robot_mode == RobotMode::PowerOn && self.booted_at_s.is_some_and(|t| self.time_s >= t) {
            self.robot_mode = RobotMode::Idle;
        }
        if self.runtime == Runtime::Playing {
            self.run_program();
        }
        self.step_motion();
        if let Some(region) = self.stop_region {
            let p = self.tcp_pose();
            if self.motion.is_some() && region.contains([p[0], p[1], p[2]]) {
                self.protective_stop("the TCP entered the protective-stop region");
            }
        }
    }

    fn step_motion(&mut self) {
        let before = self.q;
        let Some(motion) = self.motion.as_mut() else {
            self.qd = [0.0; 6];
            return;
        };
        let step = motion.step(self.dt);
        let next_q = match &motion.path {
            PathKind::Joint { .. } => motion.joints_now(),
            PathKind::Linear { .. } => motion.pose_now().and_then(|tcp| {
                let flange = tcp * pose_to_isometry(&self.tcp_offset).inverse();
                self.kin.inverse(&flange, &self.q).ok()
            }),
        };
        let target = match &motion.path {
            PathKind::Joint { to, .. } => Some(*to),
            PathKind::Linear { .. } => None,
        };
        match next_q {
            Some(q) => {
                self.q = q;
                self.target_q = target.unwrap_or(q);
            }
            None => {
                self.protective_stop("no inverse kinematics along the linear path");
                return;
            }
        }
        self.qd = std::array::from_fn(|i| (self.q[i] - before[i]) / self.dt);
        if step != Step::Moving {
            self.motion = self.queued.take().map(|mut m| {
                // The queued move starts where the arm came to rest.
                if let PathKind::Joint { to, .. } = m.path {
                    m = Motion::joint(self.q, to, m.v_max, m.a_max);
                } else if let PathKind::Linear { to, .. } = m.path {
                    m = Motion::linear(pose_to_isometry(&self.tcp_pose()), to, m.v_max, m.a_max);
                }
                m
            });
            if self.motion.is_some() {
                self.motion_started_at_s = Some(self.time_s);
            } else {
                self.qd = [0.0; 6];
            }
        }
    }

    fn run_program(&mut self) {
        match std::mem::replace(&mut self.program, Program::None) {
            Program::Pickcell(mut p) => {
                self.run_pickcell(&mut p);
                self.program = Program::Pickcell(p);
            }
            Program::UrRtde(mut p) => {
                self.run_ur_rtde(&mut p);
                self.program = Program::UrRtde(p);
            }
            Program::Other(name) => {
                self.log(format!(
                    "pickcell-ursim does not interpret '{name}'; it ends at once"
                ));
                self.program = Program::Other(name);
                self.runtime = Runtime::Stopped;
            }
            other => self.program = other,
        }
    }

    fn vector6(&self, base: usize) -> [f64; 6] {
        std::array::from_fn(|i| self.in_double.get(base + i).copied().unwrap_or_default())
    }

    fn run_pickcell(&mut self, p: &mut PickcellProgram) {
        let r = p.params.registers;
        let ii = |s: &Self, off: u32| {
            s.in_int
                .get((r.input_int_base + off) as usize)
                .copied()
                .unwrap_or_default()
        };
        let id = |s: &Self, off: u32| {
            s.in_double
                .get((r.input_double_base + off) as usize)
                .copied()
                .unwrap_or_default()
        };
        let out = |s: &mut Self, off: u32, v: i32| {
            if let Some(slot) = s.out_int.get_mut((r.output_int_base + off) as usize) {
                *slot = v;
            }
        };
        if !p.started {
            p.started = true;
            p.hb_last = ii(self, reg::IN_HEARTBEAT);
            p.seq_last = ii(self, reg::IN_SEQ);
            out(self, reg::OUT_ACK, p.seq_last);
            out(self, reg::OUT_DONE, p.seq_last);
            out(self, reg::OUT_STATUS, Status::Idle as i32);
        }
        // A safety stop aborted the motion: it is never reported done.
        if !matches!(self.safety_mode, SafetyMode::Normal | SafetyMode::Reduced) && p.active_seq.is_some() {
            p.active_seq = None;
            out(self, reg::OUT_STATUS, Status::Idle as i32);
        }
        // The motion thread's end: report done.
        if let Some(seq) = p.active_seq
            && self.motion.is_none()
            && self.queued.is_none()
        {
            p.active_seq = None;
            out(self, reg::OUT_DONE, seq);
            out(self, reg::OUT_STATUS, Status::Idle as i32);
        }
        let hb = ii(self, reg::IN_HEARTBEAT);
        if hb == p.hb_last {
            p.hb_still_s += self.dt;
        } else {
            p.hb_last = hb;
            p.hb_still_s = 0.0;
        }
        if p.hb_still_s > p.params.watchdog_s {
            self.stop_motion_kind(false, p.params.watchdog_decel_rad_s2);
            p.active_seq = None;
            out(self, reg::OUT_STATUS, Status::WatchdogTripped as i32);
            self.log("pickcell_control: heartbeat lost, arm stopped".into());
            self.stop_program("watchdog");
            return;
        }
        let seq = ii(self, reg::IN_SEQ);
        if seq != p.seq_last {
            p.seq_last = seq;
            let code = ii(self, reg::IN_CMD);
            out(self, reg::OUT_ACK, seq);
            let v6 = self.vector6((r.input_double_base + reg::IN_VECTOR) as usize);
            let on = ii(self, reg::IN_ARG1) != 0;
            let pin = ii(self, reg::IN_ARG0);
            match Command::from_code(code) {
                Some(Command::MoveJ) => {
                    self.start_move_j(v6, id(self, reg::IN_SPEED), id(self, reg::IN_ACCEL));
                    p.active_seq = Some(seq);
                    out(self, reg::OUT_STATUS, Status::Moving as i32);
                }
                Some(Command::MoveL) => {
                    self.start_move_l(v6, id(self, reg::IN_SPEED), id(self, reg::IN_ACCEL));
                    p.active_seq = Some(seq);
                    out(self, reg::OUT_STATUS, Status::Moving as i32);
                }
                Some(c @ (Command::StopJ | Command::StopL)) => {
                    self.stop_motion_kind(c == Command::StopL, v6[0]);
                    // Done when the arm is at rest (checked at the top of the next cycles).
                    p.active_seq = Some(seq);
                }
                Some(Command::SetDigitalOut) => {
                    self.set_digital_out(pin, on);
                    out(self, reg::OUT_DONE, seq);
                }
                Some(Command::SetToolDigitalOut) => {
                    if (0..2).contains(&pin) {
                        let bit = 1u8 << pin;
                        self.tool_do = if on {
                            self.tool_do | bit
                        } else {
                            self.tool_do & !bit
                        };
                    }
                    out(self, reg::OUT_DONE, seq);
                }
                Some(Command::SetTcp) => {
                    self.tcp_offset = v6;
                    out(self, reg::OUT_DONE, seq);
                }
                Some(Command::SetPayload) => {
                    self.payload_kg = v6[0];
                    self.payload_cog_m = [v6[1], v6[2], v6[3]];
                    out(self, reg::OUT_DONE, seq);
                }
                None => {
                    out(self, reg::OUT_STATUS, Status::Rejected as i32);
                    out(self, reg::OUT_DONE, seq);
                }
            }
        }
        p.loops = p.loops.wrapping_add(1);
        out(self, reg::OUT_LOOPS, p.loops);
    }

    fn stop_motion_kind(&mut self, linear: bool, decel: f64) {
        // stopj takes rad/s², stopl m/s²: the path units of joint and linear moves.
        let is_linear = matches!(
            self.motion.as_ref().map(|m| &m.path),
            Some(PathKind::Linear { .. })
        );
        let decel = if linear == is_linear {
            decel
        } else {
            decel.max(1.0)
        };
        self.stop_motion(decel);
    }

    /// Sets a standard (0-7) or configurable (8-15) digital output.
    pub fn set_digital_out(&mut self, pin: i32, on: bool) {
        let apply = |bits: u8, bit: u8| if on { bits | bit } else { bits & !bit };
        match pin {
            0..=7 => self.standard_do = apply(self.standard_do, 1 << pin),
            8..=15 => self.configurable_do = apply(self.configurable_do, 1 << (pin - 8)),
            _ => self.log(format!("set_standard_digital_out: no pin {pin}")),
        }
    }

    fn run_ur_rtde(&mut self, p: &mut UrRtdeProgram) {
        let o = p.offset;
        let in_i = |s: &Self, i: usize| s.in_int.get(o + i).copied().unwrap_or_default();
        let cmd = in_i(self, 0);
        let set_out0 = |s: &mut Self, v: i32| {
            if let Some(slot) = s.out_int.get_mut(o) {
                *slot = v;
            }
        };
        if p.pending_move && self.motion.is_none() && self.queued.is_none() {
            p.pending_move = false;
            set_out0(self, 2);
        } else if cmd == 0 {
            p.executing = false;
            p.pending_move = false;
            set_out0(self, 1);
        } else if !p.executing {
            p.executing = true;
            let v6 = self.vector6(o);
            let speed = self.in_double.get(o + 6).copied().unwrap_or_default();
            let accel = self.in_double.get(o + 7).copied().unwrap_or_default();
            let is_async = in_i(self, 1) != 0;
            tracing::debug!(cmd, is_async, ?v6, speed, accel, "ur_rtde command");
            match cmd {
                1 => self.start_move_j(v6, speed, accel),
                3 => self.start_move_l(v6, speed, accel),
                33 => self.stop_motion_kind(true, v6[0]),
                34 => self.stop_motion_kind(false, v6[0]),
                255 => {
                    self.stop_program("STOP_SCRIPT");
                    return;
                }
                other => self.log(format!("ur_rtde command {other} is not emulated; reported done")),
            }
            if matches!(cmd, 1 | 3) && !is_async {
                p.pending_move = true;
            } else {
                set_out0(self, 2);
            }
        }
    }

    /// The value of an output field (zero of its type for fields not modelled).
    pub fn output_value(&self, name: &str, t: ValueType) -> Value {
        let v6 = |v: [f64; 6]| Value::Vector6d(v);
        let reg_index = |prefix: &str| name.strip_prefix(prefix).and_then(|d| d.parse::<usize>().ok());
        let value = match name {
            "timestamp" => Value::Double(self.time_s),
            "actual_q" => v6(self.q),
            "target_q" => v6(self.target_q),
            "actual_qd" | "target_qd" => v6(self.qd),
            "actual_TCP_pose" | "target_TCP_pose" => v6(self.tcp_pose()),
            "tcp_offset" => v6(self.tcp_offset),
            "robot_mode" => Value::Int32(self.robot_mode.code()),
            "safety_mode" | "safety_status" => Value::Int32(self.safety_mode.code()),
            "safety_status_bits" => Value::Uint32(self.safety_status_bits()),
            "robot_status_bits" => Value::Uint32(self.robot_status_bits()),
            "runtime_state" => Value::Uint32(self.runtime.code()),
            "actual_digital_input_bits" => Value::Uint64(self.digital_in),
            "actual_digital_output_bits" => Value::Uint64(self.digital_output_bits()),
            "actual_configurable_digital_output_bits" => Value::Uint64(u64::from(self.configurable_do)),
            "actual_configurable_digital_input_bits" => Value::Uint64((self.digital_in >> 8) & 0xff),
            "speed_scaling" => Value::Double(1.0),
            "target_speed_fraction" => Value::Double(self.speed_fraction),
            "actual_main_voltage" | "actual_robot_voltage" => Value::Double(48.0),
            "joint_temperatures" => v6([30.0; 6]),
            "actual_joint_voltage" => v6([48.0; 6]),
            "joint_mode" => Value::Vector6Int32(
                [if self.robot_mode == RobotMode::Running {
                    253
                } else {
                    236
                }; 6],
            ),
            "payload" => Value::Double(self.payload_kg),
            "payload_cog" => Value::Vector3d(self.payload_cog_m),
            "standard_analog_output0" => Value::Double(self.analog_out[0]),
            "standard_analog_output1" => Value::Double(self.analog_out[1]),
            "input_bit_registers0_to_31" => Value::Uint32(self.in_bits[0] as u32),
            "input_bit_registers32_to_63" => Value::Uint32((self.in_bits[0] >> 32) as u32),
            "output_bit_registers0_to_31" => Value::Uint32(self.out_bits[0] as u32),
            "output_bit_registers32_to_63" => Value::Uint32((self.out_bits[0] >> 32) as u32),
            "actual_execution_time" => Value::Double(0.0004),
            _ => {
                if let Some(i) = reg_index("output_int_register_") {
                    Value::Int32(self.out_int.get(i).copied().unwrap_or_default())
                } else if let Some(i) = reg_index("output_double_register_") {
                    Value::Double(self.out_double.get(i).copied().unwrap_or_default())
                } else if let Some(i) = reg_index("input_int_register_") {
                    Value::Int32(self.in_int.get(i).copied().unwrap_or_default())
                } else if let Some(i) = reg_index("input_double_register_") {
                    Value::Double(self.in_double.get(i).copied().unwrap_or_default())
                } else if let Some(i) = reg_index("output_bit_register_") {
                    Value::Bool((64..128).contains(&i) && (self.out_bits[1] >> (i - 64)) & 1 == 1)
                } else if let Some(i) = reg_index("input_bit_register_") {
                    Value::Bool((64..128).contains(&i) && (self.in_bits[1] >> (i - 64)) & 1 == 1)
                } else {
                    t.zero()
                }
            }
        };
        if value.value_type() == t { value } else { t.zero() }
    }

    /// Applies the values of an input data package.
    pub fn apply_inputs(&mut self, names: &[String], values: &[Value]) {
        let mut std_mask = 0u8;
        let mut std_val = 0u8;
        let mut cfg_mask = 0u8;
        let mut cfg_val = 0u8;
        let mut tool_mask = 0u8;
        let mut tool_val = 0u8;
        let mut slider_mask = 0u32;
        let mut slider = None;
        let mut analog_mask = 0u8;
        let mut analog = [None, None];
        let reg_index =
            |name: &str, prefix: &str| name.strip_prefix(prefix).and_then(|d| d.parse::<usize>().ok());
        for (name, value) in names.iter().zip(values) {
            let n = name.as_str();
            match (n, *value) {
                ("standard_digital_output_mask", Value::Uint8(v)) => std_mask = v,
                ("standard_digital_output", Value::Uint8(v)) => std_val = v,
                ("configurable_digital_output_mask", Value::Uint8(v)) => cfg_mask = v,
                ("configurable_digital_output", Value::Uint8(v)) => cfg_val = v,
                ("tool_digital_output_mask", Value::Uint8(v)) => tool_mask = v,
                ("tool_digital_output", Value::Uint8(v)) => tool_val = v,
                ("speed_slider_mask", Value::Uint32(v)) => slider_mask = v,
                ("speed_slider_fraction", Value::Double(v)) => slider = Some(v),
                ("standard_analog_output_mask", Value::Uint8(v)) => analog_mask = v,
                ("standard_analog_output_0", Value::Double(v)) => analog[0] = Some(v),
                ("standard_analog_output_1", Value::Double(v)) => analog[1] = Some(v),
                ("external_force_torque", Value::Vector6d(v)) => self.external_wrench = v,
                ("input_bit_registers0_to_31", Value::Uint32(v)) => {
                    self.in_bits[0] = (self.in_bits[0] & !0xffff_ffff) | u64::from(v);
                }
                ("input_bit_registers32_to_63", Value::Uint32(v)) => {
                    self.in_bits[0] = (self.in_bits[0] & 0xffff_ffff) | (u64::from(v) << 32);
                }
                (_, Value::Int32(v)) => {
                    if let Some(slot) =
                        reg_index(n, "input_int_register_").and_then(|i| self.in_int.get_mut(i))
                    {
                        *slot = v;
                    }
                }
                (_, Value::Double(v)) => {
                    if let Some(slot) =
                        reg_index(n, "input_double_register_").and_then(|i| self.in_double.get_mut(i))
                    {
                        *slot = v;
                    }
                }
                (_, Value::Bool(v)) => {
                    if let Some(i) = reg_index(n, "input_bit_register_").filter(|i| (64..128).contains(i)) {
                        let bit = 1u64 << (i - 64);
                        self.in_bits[1] = if v {
                            self.in_bits[1] | bit
                        } else {
                            self.in_bits[1] & !bit
                        };
                    }
                }
                _ => {}
            }
        }
        self.standard_do = (self.standard_do & !std_mask) | (std_val & std_mask);
        self.configurable_do = (self.configurable_do & !cfg_mask) | (cfg_val & cfg_mask);
        self.tool_do = ((self.tool_do & !tool_mask) | (tool_val & tool_mask)) & 0b11;
        if slider_mask & 1 == 1
            && let Some(f) = slider
        {
            self.speed_fraction = f.clamp(0.0, 1.0);
        }
        for (i, a) in analog.iter().enumerate() {
            if analog_mask & (1 << i) != 0
                && let Some(v) = a
            {
                self.analog_out[i] = *v;
            }
        }
    }
}
