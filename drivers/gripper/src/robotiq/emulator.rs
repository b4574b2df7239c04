//! An emulated Robotiq 2F gripper behind the URCap's text socket, for tests and the
//! simulated controller.
//!
//! [`RobotiqEmulator::spawn`] binds a loopback address (port 0 for any free one) and serves
//! the protocol [`super`] describes: `SET VAR n [VAR n ...]` answered by `ack`, `GET VAR`
//! answered by `VAR n\n`. One gripper state is shared by all connections, as on the robot.
//!
//! Timing: activation (`SET ACT 1` from reset) takes [`EmulatorConfig::activation_time`]
//! with `STA 1`, then `STA 3`. A motion (`GTO 1` with `POS`, `SPE`, `FOR`) moves the position
//! count linearly at the speed `SPE` selects within the model's range; `PRE` echoes the
//! request at once. Closing onto the configured inner object stops the fingers at its width
//! with `OBJ 2`; opening into the configured outer object stops them with `OBJ 1`; arriving
//! gives `OBJ 3`; `OBJ 0` while moving (and while `GTO` is 0). State is computed from the
//! tokio clock when asked, so tests on a paused clock see exact timing.
//!
//! Choices of this emulator where the real URCap's behaviour is not documented: position
//! count to width is linear over the full stroke (count 0 open, 255 closed); a malformed line
//! or an unknown command is answered `?\n`; an unknown variable in `GET` is answered
//! `VAR ?\n` (the form the URCap uses when values are not readable, in an emergency stop);
//! activation leaves the fingers where they were.

use std::io;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::Instant;

use super::RobotiqModel;

/// Longest command line the emulator accepts; a longer one closes the connection.
pub const MAX_LINE_BYTES: usize = 1024;

/// What the emulated gripper is and what lies between its fingers.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    /// Which gripper: stroke, speed and force ranges.
    pub model: RobotiqModel,
    /// How long activation takes (`STA 1` before `STA 3`).
    pub activation_time: Duration,
    /// Width of an object between the fingers, metres: closing stops there with `OBJ 2`.
    pub inner_object_width_m: Option<f64>,
    /// Width of an object around the fingers, metres: opening stops there with `OBJ 1`.
    pub outer_object_width_m: Option<f64>,
    /// Start already activated (`STA 3`), as after a program that activated it.
    pub start_active: bool,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            model: RobotiqModel::TwoF85,
            activation_time: Duration::from_millis(1500),
            inner_object_width_m: None,
            outer_object_width_m: None,
            start_active: false,
        }
    }
}

/// The emulated gripper's state at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmulatorSnapshot {
    /// `ACT` as last set.
    pub act: u8,
    /// `GTO` as last set.
    pub gto: u8,
    /// `STA`: 0 reset, 1 activating, 3 active.
    pub sta: u8,
    /// `OBJ`: 0 moving, 1 stopped on an outer object, 2 on an inner object, 3 at the request.
    pub obj: u8,
    /// `PRE`: the position request echo.
    pub pre: u8,
    /// `POS`: the current position count (0 open, 255 closed).
    pub position_count: u8,
    /// The current opening, metres.
    pub width_m: f64,
    /// `FLT`: the fault code, 0 when none.
    pub fault: u8,
    /// `SPE` as last set.
    pub speed: u8,
    /// `FOR` as last set.
    pub force: u8,
    /// True when the fingers rest on an object (`OBJ` 1 or 2).
    pub holding: bool,
}

#[derive(Debug, Clone, Copy)]
enum Activation {
    Reset,
    Activating { done_at: Instant },
    Active,
}

#[derive(Debug, Clone, Copy)]
struct Motion {
    start: Instant,
    from_count: f64,
    /// Where the fingers stop: the request, or an object in the way.
    stop_count: f64,
    /// OBJ when stopped there.
    stop_obj: u8,
    counts_per_s: f64,
}

#[derive(Debug)]
struct Device {
    config: EmulatorConfig,
    act: u8,
    gto: u8,
    atr: u8,
    adr: u8,
    pos_request: u8,
    pre: u8,
    speed: u8,
    force: u8,
    fault: u8,
    estop: bool,
    activation: Activation,
    motion: Option<Motion>,
    rest_count: f64,
    rest_obj: u8,
    corrupt_next_reply: bool,
}

impl Device {
    fn new(config: EmulatorConfig) -> Self {
        let active = config.start_active;
        Self {
            config,
            act: u8::from(active),
            gto: 0,
            atr: 0,
            adr: 0,
            pos_request: 0,
            pre: 0,
            speed: 0,
            force: 0,
            fault: 0,
            estop: false,
            activation: if active {
                Activation::Active
            } else {
                Activation::Reset
            },
            motion: None,
            rest_count: 0.0,
            rest_obj: 3,
            corrupt_next_reply: false,
        }
    }

    fn count_for_width(&self, width_m: f64) -> f64 {
        let stroke = self.config.model.stroke_m();
        ((1.0 - width_m / stroke) * 255.0).clamp(0.0, 255.0)
    }

    fn sta(&mut self, now: Instant) -> u8 {
        if let Activation::Activating { done_at } = self.activation
            && now >= done_at
        {
            self.activation = Activation::Active;
        }
        match self.activation {
            Activation::Reset => 0,
            Activation::Activating { .. } => 1,
            Activation::Active => 3,
        }
    }

    /// Position count and OBJ now; settles a finished motion.
    fn position(&mut self, now: Instant) -> (f64, u8) {
        if let Some(m) = self.motion {
            let travelled = m.counts_per_s * now.saturating_duration_since(m.start).as_secs_f64();
            let span = m.stop_count - m.from_count;
            if travelled >= span.abs() {
                self.rest_count = m.stop_count;
                self.rest_obj = m.stop_obj;
                self.motion = None;
            } else {
                return (m.from_count + travelled * span.signum(), 0);
            }
        }
        (self.rest_count, self.rest_obj)
    }

    fn obj(&mut self, now: Instant) -> u8 {
        let (_, obj) = self.position(now);
        if self.gto == 0 { 0 } else { obj }
    }

    fn freeze(&mut self, now: Instant) {
        let (count, obj) = self.position(now);
        self.motion = None;
        self.rest_count = count;
        self.rest_obj = if obj == 0 { 3 } else { obj };
    }

    fn start_motion(&mut self, now: Instant) {
        let (from, _) = self.position(now);
        self.motion = None;
        let target = f64::from(self.pos_request);
        let model = self.config.model;
        let (v_min, v_max) = model.speed_range_m_s();
        let speed_m_s = v_min + (v_max - v_min) * f64::from(self.speed) / 255.0;
        let counts_per_s = speed_m_s / model.stroke_m() * 255.0;
        let (mut stop_count, mut stop_obj) = (target, 3);
        if target > from
            && let Some(w) = self.config.inner_object_width_m
        {
            let at = self.count_for_width(w);
            if at > from && at <= target {
                (stop_count, stop_obj) = (at, 2);
            }
        }
        if target < from
            && let Some(w) = self.config.outer_object_width_m
        {
            let at = self.count_for_width(w);
            if at < from && at >= target {
                (stop_count, stop_obj) = (at, 1);
            }
        }
        if (stop_count - from).abs() < 1e-9 {
            self.rest_count = stop_count;
            self.rest_obj = stop_obj;
            return;
        }
        self.motion = Some(Motion {
            start: now,
            from_count: from,
            stop_count,
            stop_obj,
            counts_per_s,
        });
    }

    fn snapshot(&mut self, now: Instant) -> EmulatorSnapshot {
        let sta = self.sta(now);
        let obj = self.obj(now);
        let (count, _) = self.position(now);
        EmulatorSnapshot {
            act: self.act,
            gto: self.gto,
            sta,
            obj,
            pre: self.pre,
            position_count: count.round() as u8,
            width_m: self.config.model.stroke_m() * (1.0 - count / 255.0),
            fault: self.fault,
            speed: self.speed,
            force: self.force,
            holding: matches!(obj, 1 | 2),
        }
    }

    /// Handles one command line; the reply bytes.
    fn handle_line(&mut self, line: &str, now: Instant) -> String {
        let reply = self.reply_for(line, now);
        if self.corrupt_next_reply {
            self.corrupt_next_reply = false;
            return "%garbled reply%\n".to_string();
        }
        reply
    }

    fn reply_for(&mut self, line: &str, now: Instant) -> String {
        let mut words = line.split_ascii_whitespace();
        match words.next() {
            Some("GET") => match (words.next(), words.next()) {
                (Some(var), None) => self.get(var, now),
                _ => "?\n".to_string(),
            },
            Some("SET") => {
                let rest: Vec<&str> = words.collect();
                if rest.is_empty() || !rest.len().is_multiple_of(2) {
                    return "?\n".to_string();
                }
                let mut values = Vec::with_capacity(rest.len() / 2);
                for pair in rest.chunks(2) {
                    match (settable(pair[0]), pair[1].parse::<u8>()) {
                        (true, Ok(v)) => values.push((pair[0], v)),
                        _ => return "?\n".to_string(),
                    }
                }
                self.set(&values, now);
                "ack".to_string()
            }
            _ => "?\n".to_string(),
        }
    }

    fn get(&mut self, var: &str, now: Instant) -> String {
        if self.estop {
            return format!("{var} ?\n");
        }
        let value = match var {
            "ACT" => self.act,
            "GTO" => self.gto,
            "ATR" => self.atr,
            "ADR" | "ARD" => self.adr,
            "FOR" => self.force,
            "SPE" => self.speed,
            "POS" => self.position(now).0.round() as u8,
            "STA" => self.sta(now),
            "PRE" => self.pre,
            "OBJ" => self.obj(now),
            "FLT" => self.fault,
            _ => return format!("{var} ?\n"),
        };
        format!("{var} {value}\n")
    }

    fn set(&mut self, values: &[(&str, u8)], now: Instant) {
        let mut motion_request = false;
        for &(var, v) in values {
            match var {
                "ACT" => {
                    if v == 0 {
                        self.freeze(now);
                        self.act = 0;
                        self.gto = 0;
                        self.activation = Activation::Reset;
                    } else if self.act == 0 {
                        self.act = 1;
                        self.activation = Activation::Activating {
                            done_at: now + self.config.activation_time,
                        };
                    }
                }
                "GTO" => {
                    motion_request |= v != 0;
                    if v == 0 {
                        self.freeze(now);
                    }
                    self.gto = u8::from(v != 0);
                }
                "ATR" => self.atr = v,
                "ADR" | "ARD" => self.adr = v,
                "POS" => {
                    self.pos_request = v;
                    motion_request = true;
                }
                "SPE" => {
                    self.speed = v;
                    motion_request = true;
                }
                "FOR" => {
                    self.force = v;
                    motion_request = true;
                }
                _ => {}
            }
        }
        let active = self.act == 1 && self.sta(now) == 3;
        if active && self.gto == 1 && motion_request && self.fault == 0 && !self.estop {
            self.pre = self.pos_request;
            self.start_motion(now);
        }
    }
}

fn settable(var: &str) -> bool {
    matches!(var, "ACT" | "GTO" | "ATR" | "ADR" | "ARD" | "POS" | "SPE" | "FOR")
}

#[derive(Debug)]
struct Shared {
    // Short critical sections only (no .await while held): every connection task and the
    // test's handle read and change the one gripper state.
    device: Mutex<Device>,
    // Bumped by `drop_connections`: every connection task ends when it changes.
    drop_generation: watch::Sender<u64>,
}

impl Shared {
    fn device(&self) -> std::sync::MutexGuard<'_, Device> {
        // The state stays consistent across a panicking holder (plain value updates).
        self.device.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// A running emulated gripper. Dropping it stops the server and its connections.
#[derive(Debug)]
pub struct RobotiqEmulator {
    local_addr: SocketAddr,
    shared: Arc<Shared>,
    shutdown: watch::Sender<bool>,
    task: Option<JoinHandle<()>>,
}

impl RobotiqEmulator {
    /// Binds `addr` (loopback only; port 0 picks a free port) and starts serving. Errors when
    /// the address is not loopback or cannot be bound.
    pub async fn spawn(addr: SocketAddr, config: EmulatorConfig) -> io::Result<Self> {
        if !addr.ip().is_loopback() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("the Robotiq emulator serves loopback addresses only, not {addr}"),
            ));
        }
        let listener = TcpListener::bind(addr).await?;
        let local_addr = listener.local_addr()?;
        let (drop_generation, _) = watch::channel(0u64);
        let shared = Arc::new(Shared {
            device: Mutex::new(Device::new(config)),
            drop_generation,
        });
        let (shutdown, shutdown_rx) = watch::channel(false);
        let task = tokio::spawn(accept_loop(listener, Arc::clone(&shared), shutdown_rx));
        tracing::debug!(%local_addr, "robotiq emulator listening");
        Ok(Self {
            local_addr,
            shared,
            shutdown,
            task: Some(task),
        })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The gripper's state now.
    pub fn snapshot(&self) -> EmulatorSnapshot {
        self.shared.device().snapshot(Instant::now())
    }

    /// Puts an object of this width between the fingers (`None`: nothing), for the next motion.
    pub fn set_inner_object(&self, width_m: Option<f64>) {
        self.shared.device().config.inner_object_width_m = width_m;
    }

    /// Puts an object of this width around the fingers (`None`: nothing), for the next motion.
    pub fn set_outer_object(&self, width_m: Option<f64>) {
        self.shared.device().config.outer_object_width_m = width_m;
    }

    /// Sets the fault code `FLT` reports (0 clears it). While non-zero no motion starts, and a
    /// running one stops.
    pub fn inject_fault(&self, code: u8) {
        let mut device = self.shared.device();
        device.fault = code;
        if code != 0 {
            device.freeze(Instant::now());
        }
    }

    /// Emergency stop: while on, every `GET` is answered `VAR ?` and motions stop.
    pub fn set_emergency_stop(&self, on: bool) {
        let mut device = self.shared.device();
        device.estop = on;
        if on {
            device.freeze(Instant::now());
        }
    }

    /// The next reply to any command is a garbled line instead of the real answer.
    pub fn corrupt_next_reply(&self) {
        self.shared.device().corrupt_next_reply = true;
    }

    /// Closes every open connection (the server goes on accepting new ones).
    pub fn drop_connections(&self) {
        self.shared.drop_generation.send_modify(|g| *g += 1);
    }

    /// Stops accepting and closes every connection; waits for the server task.
    pub async fn shutdown(mut self) {
        // Nobody may be listening any more: that is fine, the tasks are gone then.
        let _ = self.shutdown.send(true);
        if let Some(task) = self.task.take()
            && let Err(e) = task.await
        {
            tracing::warn!(error = %e, "robotiq emulator task ended abnormally");
        }
    }
}

impl Drop for RobotiqEmulator {
    fn drop(&mut self) {
        // Tells the accept loop and connections to end; they may already have.
        let _ = self.shutdown.send(true);
    }
}

async fn accept_loop(listener: TcpListener, shared: Arc<Shared>, mut shutdown: watch::Receiver<bool>) {
    let mut connections = tokio::task::JoinSet::new();
    loop {
        tokio::select! {
            changed = shutdown.changed() => {
                if changed.is_err() || *shutdown.borrow() {
                    break;
                }
            }
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    tracing::debug!(%peer, "robotiq emulator: connection");
                    let shared = Arc::clone(&shared);
                    let shutdown = shutdown.clone();
                    connections.spawn(serve(stream, shared, shutdown));
                }
                Err(e) => {
                    tracing::warn!(error = %e, "robotiq emulator: accept failed");
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
            },
            Some(_) = connections.join_next(), if !connections.is_empty() => {}
        }
    }
    connections.shutdown().await;
}

async fn serve(stream: TcpStream, shared: Arc<Shared>, mut shutdown: watch::Receiver<bool>) {
    let mut dropped = shared.drop_generation.subscribe();
    let (read, mut write) = stream.into_split();
    let mut reader = BufReader::new(read);
    let mut line = Vec::with_capacity(128);
    loop {
        line.clear();
        let mut limited = (&mut reader).take(MAX_LINE_BYTES as u64 + 1);
        let read = tokio::select! {
            _ = shutdown.changed() => return,
            _ = dropped.changed() => return,
            read = limited.read_until(b'\n', &mut line) => read,
        };
        match read {
            Ok(0) | Err(_) => return,
            Ok(_) => {}
        }
        if line.len() > MAX_LINE_BYTES {
            tracing::warn!("robotiq emulator: line over {MAX_LINE_BYTES} bytes, closing");
            // Best effort: the connection is closed right after.
            let _ = write.write_all(b"?\n").await;
            return;
        }
        let text = String::from_utf8_lossy(&line);
        let text = text.trim_end_matches(['\n', '\r']);
        let reply = shared.device().handle_line(text, Instant::now());
        if write.write_all(reply.as_bytes()).await.is_err() {
            return;
        }
    }
}
