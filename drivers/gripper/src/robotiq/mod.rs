//! Robotiq 2F-85 and 2F-140 grippers over the Robotiq URCap's text socket.
//!
//! The URCap on the UR controller listens on TCP port 63352 and relays a small text protocol
//! to the gripper's registers. Each command is one line ending in `\n`:
//! - `SET VAR n [VAR n ...]`: sets one or more variables, answered by the three bytes `ack`.
//! - `GET VAR`: answered by the line `VAR n\n`, or `VAR ?\n` when values cannot be read (the
//!   controller in emergency stop).
//!
//! Variables: `ACT` activate (1) or reset (0); `GTO` go to the request (1) or stop (0); `POS`
//! position request, 0 open to 255 closed; `SPE` speed and `FOR` force, 0-255 within the
//! model's range; `ATR`/`ADR` automatic release. Read-only: `STA` activation status (0 reset,
//! 1 activating, 3 active), `PRE` the echo of the position request, `OBJ` object detection (0
//! moving, 1 stopped on an outer object while opening, 2 stopped on an inner object while
//! closing, 3 at the requested position, no object), `FLT` fault code (0 none).
//!
//! [`RobotiqGripper`] implements [`Gripper`] over one connection, owned by one background task
//! that sends the commands and polls `STA`, `OBJ`, `POS`, `PRE` and `FLT`. A motion's handle
//! resolves once `PRE` echoes the request and `OBJ` says the fingers stopped. Any connection or
//! protocol error ends the task (the stream may be out of step): the error is in
//! [`Gripper::status`] and later commands fail with [`GripperError::Disconnected`]; build a new
//! gripper to reconnect.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::sync::mpsc;
use tokio::time::Instant;

use crate::{
    Capabilities, CloseRequest, GripCompleter, GripDone, GripHandle, Gripper, GripperError, GripperStatus,
};

pub mod emulator;

/// The URCap's socket port.
pub const DEFAULT_PORT: u16 = 63352;

/// Longest reply line the client accepts.
const MAX_REPLY_BYTES: usize = 256;

/// The Robotiq 2F models: stroke, speed and force ranges from their specifications.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RobotiqModel {
    /// 2F-85: 85 mm stroke, 20-150 mm/s, 20-235 N.
    #[serde(rename = "2f-85")]
    TwoF85,
    /// 2F-140: 140 mm stroke, 30-250 mm/s, 10-125 N.
    #[serde(rename = "2f-140")]
    TwoF140,
}

impl RobotiqModel {
    /// Largest opening, metres.
    pub fn stroke_m(self) -> f64 {
        match self {
            Self::TwoF85 => 0.085,
            Self::TwoF140 => 0.140,
        }
    }

    /// Finger speed at `SPE` 0 and 255, m/s.
    pub fn speed_range_m_s(self) -> (f64, f64) {
        match self {
            Self::TwoF85 => (0.020, 0.150),
            Self::TwoF140 => (0.030, 0.250),
        }
    }

    /// Grip force at `FOR` 0 and 255, newtons.
    pub fn force_range_n(self) -> (f64, f64) {
        match self {
            Self::TwoF85 => (20.0, 235.0),
            Self::TwoF140 => (10.0, 125.0),
        }
    }

    /// The position count for an opening (linear over the stroke: 0 open, 255 closed).
    pub fn width_to_count(self, width_m: f64) -> Result<u8, GripperError> {
        let stroke = self.stroke_m();
        if !(0.0..=stroke).contains(&width_m) {
            return Err(GripperError::Refused(format!(
                "width {width_m} m is outside the {self:?}'s stroke 0..{stroke} m"
            )));
        }
        Ok(((1.0 - width_m / stroke) * 255.0).round() as u8)
    }

    /// The opening for a position count, metres.
    pub fn count_to_width(self, count: u8) -> f64 {
        self.stroke_m() * (1.0 - f64::from(count) / 255.0)
    }

    /// The `FOR` count for a force.
    pub fn force_to_count(self, force_n: f64) -> Result<u8, GripperError> {
        let (lo, hi) = self.force_range_n();
        scale_to_count(force_n, lo, hi).ok_or_else(|| {
            GripperError::Refused(format!(
                "force {force_n} N is outside the {self:?}'s range {lo}..{hi} N"
            ))
        })
    }

    /// The `SPE` count for a finger speed.
    pub fn speed_to_count(self, speed_m_s: f64) -> Result<u8, GripperError> {
        let (lo, hi) = self.speed_range_m_s();
        scale_to_count(speed_m_s, lo, hi).ok_or_else(|| {
            GripperError::Refused(format!(
                "speed {speed_m_s} m/s is outside the {self:?}'s range {lo}..{hi} m/s"
            ))
        })
    }
}

fn scale_to_count(value: f64, lo: f64, hi: f64) -> Option<u8> {
    (lo..=hi)
        .contains(&value)
        .then(|| ((value - lo) / (hi - lo) * 255.0).round() as u8)
}

/// Configuration of a [`RobotiqGripper`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotiqConfig {
    /// `host:port` of the URCap socket (the robot's address, port 63352).
    pub address: String,
    /// Which gripper.
    pub model: RobotiqModel,
    /// Finger speed for every motion, m/s.
    pub speed_m_s: f64,
    /// Grip force when a close names none, newtons.
    pub force_n: f64,
    /// How long to wait for each reply, seconds.
    pub reply_timeout_s: f64,
    /// How long activation may take, seconds.
    pub activation_timeout_s: f64,
    /// How long a motion may take before its handle gives a timeout, seconds.
    pub motion_timeout_s: f64,
    /// How often the status is polled, seconds.
    pub poll_period_s: f64,
}

impl RobotiqConfig {
    /// Defaults for a 2F-85 at `address`: half speed, 100 N, 1 s replies, 5 s activation, 5 s
    /// motions, 20 ms polling.
    pub fn new(address: impl Into<String>) -> Self {
        Self {
            address: address.into(),
            model: RobotiqModel::TwoF85,
            speed_m_s: 0.085,
            force_n: 100.0,
            reply_timeout_s: 1.0,
            activation_timeout_s: 5.0,
            motion_timeout_s: 5.0,
            poll_period_s: 0.02,
        }
    }

    /// Every invalid key, one error each.
    pub fn problems(&self) -> Vec<GripperError> {
        let mut problems = Vec::new();
        let mut bad = |key: &str, reason: String| {
            problems.push(GripperError::Config {
                key: key.into(),
                reason,
            });
        };
        if self.address.trim().is_empty() {
            bad("address", "must be host:port".into());
        }
        if let Err(e) = self.model.speed_to_count(self.speed_m_s) {
            bad("speed_m_s", e.to_string());
        }
        if let Err(e) = self.model.force_to_count(self.force_n) {
            bad("force_n", e.to_string());
        }
        for (key, value) in [
            ("reply_timeout_s", self.reply_timeout_s),
            ("activation_timeout_s", self.activation_timeout_s),
            ("motion_timeout_s", self.motion_timeout_s),
            ("poll_period_s", self.poll_period_s),
        ] {
            if !(value.is_finite() && value > 0.0 && value < 3600.0) {
                bad(key, format!("{value} s must be positive and under an hour"));
            }
        }
        problems
    }
}

/// One line-oriented connection to the URCap socket.
#[derive(Debug)]
struct Connection {
    reader: BufReader<OwnedReadHalf>,
    writer: OwnedWriteHalf,
    peer: String,
    reply_timeout: Duration,
}

impl Connection {
    async fn connect(address: &str, reply_timeout: Duration) -> Result<Self, GripperError> {
        let stream = tokio::time::timeout(reply_timeout, TcpStream::connect(address))
            .await
            .map_err(|_| GripperError::Disconnected {
                peer: address.into(),
                reason: format!("connect timed out after {reply_timeout:?}"),
            })?
            .map_err(|e| GripperError::Disconnected {
                peer: address.into(),
                reason: format!("connect: {e}"),
            })?;
        // Small request/reply lines: send each at once.
        stream.set_nodelay(true).map_err(|e| GripperError::Disconnected {
            peer: address.into(),
            reason: format!("set_nodelay: {e}"),
        })?;
        let (read, writer) = stream.into_split();
        Ok(Self {
            reader: BufReader::new(read),
            writer,
            peer: address.into(),
            reply_timeout,
        })
    }

    fn lost(&self, what: &str, e: impl std::fmt::Display) -> GripperError {
        GripperError::Disconnected {
            peer: self.peer.clone(),
            reason: format!("{what}: {e}"),
        }
    }

    async fn send(&mut self, line: &str) -> Result<(), GripperError> {
        self.writer
            .write_all(line.as_bytes())
            .await
            .map_err(|e| self.lost("write", e))
    }

    async fn read_byte(&mut self) -> Result<u8, GripperError> {
        match self.reader.read_u8().await {
            Ok(b) => Ok(b),
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                Err(self.lost("read", "connection closed by the gripper"))
            }
            Err(e) => Err(self.lost("read", e)),
        }
    }

    /// `SET` with the pairs, expecting `ack`.
    async fn set(&mut self, pairs: &[(&str, u8)]) -> Result<(), GripperError> {
        let mut line = String::from("SET");
        for (var, value) in pairs {
            line.push_str(&format!(" {var} {value}"));
        }
        line.push('\n');
        self.send(&line).await?;
        let limit = self.reply_timeout;
        let reply = tokio::time::timeout(limit, self.read_ack())
            .await
            .map_err(|_| GripperError::Timeout { after: limit })??;
        match reply {
            None => Ok(()),
            Some(other) => Err(GripperError::Protocol(format!(
                "reply to `{}` from {}: expected `ack`, got `{}`",
                line.trim_end(),
                self.peer,
                other.escape_debug()
            ))),
        }
    }

    /// Reads `ack` (None) or the unexpected reply line (Some). Leading line ends (a stray
    /// newline after an earlier `ack`) are skipped.
    async fn read_ack(&mut self) -> Result<Option<String>, GripperError> {
        let mut got = Vec::with_capacity(8);
        loop {
            let b = self.read_byte().await?;
            if got.is_empty() && (b == b'\n' || b == b'\r') {
                continue;
            }
            if b == b'\n' {
                break;
            }
            got.push(b);
            if got == b"ack" {
                return Ok(None);
            }
            if !b"ack".starts_with(&got) && got.len() >= MAX_REPLY_BYTES {
                break;
            }
        }
        Ok(Some(String::from_utf8_lossy(&got).into_owned()))
    }

    async fn read_line(&mut self) -> Result<String, GripperError> {
        let mut line = Vec::with_capacity(16);
        loop {
            line.clear();
            let n = (&mut self.reader)
                .take(MAX_REPLY_BYTES as u64)
                .read_until(b'\n', &mut line)
                .await
                .map_err(|e| self.lost("read", e))?;
            if n == 0 {
                return Err(self.lost("read", "connection closed by the gripper"));
            }
            if line.last() != Some(&b'\n') && line.len() >= MAX_REPLY_BYTES {
                return Err(GripperError::Protocol(format!(
                    "reply from {} longer than {MAX_REPLY_BYTES} bytes",
                    self.peer
                )));
            }
            let text = String::from_utf8_lossy(&line).trim().to_string();
            if !text.is_empty() {
                return Ok(text);
            }
        }
    }

    /// `GET var`: `Some(value)`, or `None` when the gripper answers `?` (not readable).
    async fn get(&mut self, var: &str) -> Result<Option<u8>, GripperError> {
        self.send(&format!("GET {var}\n")).await?;
        let limit = self.reply_timeout;
        let reply = tokio::time::timeout(limit, self.read_line())
            .await
            .map_err(|_| GripperError::Timeout { after: limit })??;
        let mut words = reply.split_ascii_whitespace();
        match (words.next(), words.next(), words.next()) {
            (Some(name), Some("?"), None) if name == var => Ok(None),
            (Some(name), Some(value), None) if name == var => value.parse::<u8>().map(Some).map_err(|_| {
                GripperError::Protocol(format!(
                    "reply to `GET {var}` from {}: value `{}` is not 0-255",
                    self.peer,
                    value.escape_debug()
                ))
            }),
            _ => Err(GripperError::Protocol(format!(
                "reply to `GET {var}` from {}: expected `{var} <0-255>`, got `{}`",
                self.peer,
                reply.escape_debug()
            ))),
        }
    }

    async fn get_known(&mut self, var: &str) -> Result<u8, GripperError> {
        self.get(var)
            .await?
            .ok_or_else(|| GripperError::Fault(format!("`{var}` not readable (emergency stop?)")))
    }
}

#[derive(Debug)]
enum Request {
    Move {
        position: u8,
        speed: u8,
        force: u8,
        completer: GripCompleter,
    },
    Stop,
}

#[derive(Debug)]
struct Shared {
    // Written by the owner task after every poll, read by `status()`: short sections, no await.
    status: Mutex<GripperStatus>,
    // Why the owner task ended, for the errors of later commands.
    ended: Mutex<Option<String>>,
}

/// A Robotiq 2F gripper over the URCap socket. Dropping it ends its background task and
/// closes the connection (the fingers stay where they are).
#[derive(Debug)]
pub struct RobotiqGripper {
    config: RobotiqConfig,
    requests: mpsc::Sender<Request>,
    shared: Arc<Shared>,
}

impl RobotiqGripper {
    /// Connects, activates the gripper when it is not active (reset, `ACT 1`, wait for `STA 3`
    /// within the activation timeout) and starts the task that owns the connection.
    pub async fn connect(config: RobotiqConfig) -> Result<Self, GripperError> {
        if let Some(problem) = config.problems().into_iter().next() {
            return Err(problem);
        }
        let reply_timeout = Duration::from_secs_f64(config.reply_timeout_s);
        let poll = Duration::from_secs_f64(config.poll_period_s);
        let mut conn = Connection::connect(&config.address, reply_timeout).await?;
        if conn.get_known("STA").await? != 3 {
            let limit = Duration::from_secs_f64(config.activation_timeout_s);
            let deadline = Instant::now() + limit;
            conn.set(&[("ACT", 0)]).await?;
            while conn.get_known("STA").await? != 0 {
                if Instant::now() >= deadline {
                    return Err(GripperError::Timeout { after: limit });
                }
                tokio::time::sleep(poll).await;
            }
            conn.set(&[("ACT", 1)]).await?;
            while conn.get_known("STA").await? != 3 {
                if Instant::now() >= deadline {
                    return Err(GripperError::Timeout { after: limit });
                }
                tokio::time::sleep(poll).await;
            }
            tracing::info!(peer = %config.address, "robotiq gripper activated");
        }
        let shared = Arc::new(Shared {
            status: Mutex::new(GripperStatus {
                ready: true,
                moving: false,
                width_m: None,
                holding: None,
                fault: None,
            }),
            ended: Mutex::new(None),
        });
        let (requests, rx) = mpsc::channel(8);
        let owner = Owner {
            conn,
            model: config.model,
            poll,
            motion_timeout: Duration::from_secs_f64(config.motion_timeout_s),
            shared: Arc::clone(&shared),
            current: None,
        };
        tokio::spawn(owner.run(rx));
        Ok(Self {
            config,
            requests,
            shared,
        })
    }

    fn submit(&self, request: Request) -> Result<(), GripperError> {
        self.requests.try_send(request).map_err(|e| match e {
            mpsc::error::TrySendError::Full(_) => {
                GripperError::Refused("gripper busy: command queue full".into())
            }
            mpsc::error::TrySendError::Closed(_) => GripperError::Disconnected {
                peer: self.config.address.clone(),
                reason: lock(&self.shared.ended)
                    .clone()
                    .unwrap_or_else(|| "connection task ended".into()),
            },
        })
    }

    fn start_move(&self, position: u8, force: u8) -> Result<GripHandle, GripperError> {
        let speed = self.config.model.speed_to_count(self.config.speed_m_s)?;
        let (handle, completer) = GripHandle::pending();
        self.submit(Request::Move {
            position,
            speed,
            force,
            completer,
        })?;
        Ok(handle)
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // Plain values: a panicking holder cannot leave them half-updated.
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Gripper for RobotiqGripper {
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            width_control: true,
            force_control: true,
            stroke_m: Some(self.config.model.stroke_m()),
            senses_object: true,
        }
    }

    fn open(&self) -> Result<GripHandle, GripperError> {
        let force = self.config.model.force_to_count(self.config.force_n)?;
        self.start_move(0, force)
    }

    fn close(&self, request: CloseRequest) -> Result<GripHandle, GripperError> {
        let position = match request.width_m {
            Some(w) => self.config.model.width_to_count(w)?,
            None => 255,
        };
        let force = self
            .config
            .model
            .force_to_count(request.force_n.unwrap_or(self.config.force_n))?;
        self.start_move(position, force)
    }

    fn status(&self) -> Result<GripperStatus, GripperError> {
        if let Some(reason) = lock(&self.shared.ended).clone() {
            return Err(GripperError::Disconnected {
                peer: self.config.address.clone(),
                reason,
            });
        }
        Ok(lock(&self.shared.status).clone())
    }

    fn stop(&self) -> Result<(), GripperError> {
        self.submit(Request::Stop)
    }
}

#[derive(Debug)]
struct Active {
    completer: GripCompleter,
    position: u8,
    started: Instant,
}

#[derive(Debug)]
struct Owner {
    conn: Connection,
    model: RobotiqModel,
    poll: Duration,
    motion_timeout: Duration,
    shared: Arc<Shared>,
    current: Option<Active>,
}

impl Owner {
    async fn run(mut self, mut requests: mpsc::Receiver<Request>) {
        let mut tick = tokio::time::interval(self.poll);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let error = loop {
            let step = tokio::select! {
                request = requests.recv() => match request {
                    Some(request) => self.handle(request).await,
                    None => return, // the gripper was dropped
                },
                _ = tick.tick() => self.poll_once().await,
            };
            if let Err(e) = step {
                break e;
            }
        };
        tracing::warn!(peer = %self.conn.peer, error = %error, "robotiq connection ended");
        let text = error.to_string();
        {
            let mut status = lock(&self.shared.status);
            status.ready = false;
            status.moving = false;
            status.fault = Some(text.clone());
        }
        *lock(&self.shared.ended) = Some(text);
        if let Some(active) = self.current.take() {
            active.completer.complete(Err(error));
        }
        // Commands still queued learn that the connection is gone.
        requests.close();
        while let Ok(request) = requests.try_recv() {
            if let Request::Move { completer, .. } = request {
                completer.complete(Err(GripperError::Disconnected {
                    peer: self.conn.peer.clone(),
                    reason: "connection ended before the command was sent".into(),
                }));
            }
        }
    }

    async fn handle(&mut self, request: Request) -> Result<(), GripperError> {
        match request {
            Request::Move {
                position,
                speed,
                force,
                completer,
            } => {
                if let Some(previous) = self.current.take() {
                    previous.completer.complete(Err(GripperError::Stopped));
                }
                let sent = self
                    .conn
                    .set(&[("POS", position), ("SPE", speed), ("FOR", force), ("GTO", 1)])
                    .await;
                if let Err(e) = sent {
                    // The motion fails with the cause; the connection is given up.
                    let reason = e.to_string();
                    completer.complete(Err(e));
                    return Err(GripperError::Disconnected {
                        peer: self.conn.peer.clone(),
                        reason,
                    });
                }
                self.current = Some(Active {
                    completer,
                    position,
                    started: Instant::now(),
                });
                Ok(())
            }
            Request::Stop => {
                self.conn.set(&[("GTO", 0)]).await?;
                if let Some(active) = self.current.take() {
                    active.completer.complete(Err(GripperError::Stopped));
                }
                Ok(())
            }
        }
    }

    async fn poll_once(&mut self) -> Result<(), GripperError> {
        let sta = self.conn.get("STA").await?;
        let obj = self.conn.get("OBJ").await?;
        let pos = self.conn.get("POS").await?;
        let pre = self.conn.get("PRE").await?;
        let flt = self.conn.get("FLT").await?;
        let (Some(sta), Some(obj), Some(pos), Some(pre), Some(flt)) = (sta, obj, pos, pre, flt) else {
            *lock(&self.shared.status) = GripperStatus {
                ready: false,
                moving: false,
                width_m: None,
                holding: None,
                fault: Some("gripper values not readable (emergency stop?)".into()),
            };
            if let Some(active) = self.current.take() {
                active.completer.complete(Err(GripperError::Fault(
                    "gripper values not readable (emergency stop?)".into(),
                )));
            }
            return Ok(());
        };
        let width_m = self.model.count_to_width(pos);
        let fault = (flt != 0).then(|| format!("FLT {flt}"));
        let moving = self.current.is_some() && obj == 0;
        *lock(&self.shared.status) = GripperStatus {
            ready: sta == 3 && flt == 0,
            moving,
            width_m: Some(width_m),
            holding: Some(matches!(obj, 1 | 2)),
            fault: fault.clone(),
        };
        if let Some(active) = self.current.take() {
            if let Some(fault) = fault {
                active.completer.complete(Err(GripperError::Fault(fault)));
            } else if sta != 3 {
                active.completer.complete(Err(GripperError::Fault(format!(
                    "gripper not active (STA {sta})"
                ))));
            } else if pre == active.position && obj != 0 {
                active.completer.complete(Ok(GripDone {
                    width_m: Some(width_m),
                    holding: Some(matches!(obj, 1 | 2)),
                }));
            } else if active.started.elapsed() > self.motion_timeout {
                active.completer.complete(Err(GripperError::Timeout {
                    after: self.motion_timeout,
                }));
            } else {
                self.current = Some(active);
            }
        }
        Ok(())
    }
}
