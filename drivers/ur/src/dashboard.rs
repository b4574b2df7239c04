//! Dashboard server client (TCP 29999): one ASCII line per command, one line per reply.
//!
//! Every reply is checked against what a controller answers on success; anything else is
//! [`UrError::DashboardReply`] carrying the whole line, and the Local-mode refusal is
//! [`UrError::NotInRemoteControl`]. The mode names shared with the simulated controller live
//! here ([`robot_mode_name`], [`safety_mode_name`]).

use std::time::Duration;

use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};

use crate::arm::{RobotMode, SafetyMode};
use crate::error::UrError;

/// The greeting a dashboard server sends on connect.
pub const GREETING: &str = "Connected: Universal Robots Dashboard Server";
/// The reply to state-changing commands in Local mode.
pub const LOCAL_MODE_REFUSAL: &str = "Command is not allowed due to safety reasons, please switch robot to Remote Control mode and reconnect to port 29999";

/// The dashboard's name of a robot mode (`Robotmode: <name>`).
pub fn robot_mode_name(mode: RobotMode) -> &'static str {
    match mode {
        RobotMode::NoController => "NO_CONTROLLER",
        RobotMode::Disconnected => "DISCONNECTED",
        RobotMode::ConfirmSafety => "CONFIRM_SAFETY",
        RobotMode::Booting => "BOOTING",
        RobotMode::PowerOff => "POWER_OFF",
        RobotMode::PowerOn => "POWER_ON",
        RobotMode::Idle => "IDLE",
        RobotMode::Backdrive => "BACKDRIVE",
        RobotMode::Running => "RUNNING",
        RobotMode::UpdatingFirmware => "UPDATING_FIRMWARE",
    }
}

/// The robot mode for a dashboard name.
pub fn robot_mode_from_name(name: &str) -> Option<RobotMode> {
    (-1..=8)
        .filter_map(RobotMode::from_code)
        .find(|m| robot_mode_name(*m) == name)
}

/// The dashboard's name of a safety mode (`Safetymode: <name>`, `Safetystatus: <name>`).
pub fn safety_mode_name(mode: SafetyMode) -> &'static str {
    match mode {
        SafetyMode::Normal => "NORMAL",
        SafetyMode::Reduced => "REDUCED",
        SafetyMode::ProtectiveStop => "PROTECTIVE_STOP",
        SafetyMode::Recovery => "RECOVERY",
        SafetyMode::SafeguardStop => "SAFEGUARD_STOP",
        SafetyMode::SystemEmergencyStop => "SYSTEM_EMERGENCY_STOP",
        SafetyMode::RobotEmergencyStop => "ROBOT_EMERGENCY_STOP",
        SafetyMode::Violation => "VIOLATION",
        SafetyMode::Fault => "FAULT",
        SafetyMode::ValidateJointId => "VALIDATE_JOINT_ID",
        SafetyMode::Undefined => "UNDEFINED_SAFETY_MODE",
        SafetyMode::AutomaticModeSafeguardStop => "AUTOMATIC_MODE_SAFEGUARD_STOP",
        SafetyMode::SystemThreePositionEnablingStop => "SYSTEM_THREE_POSITION_ENABLING_STOP",
    }
}

/// The safety mode for a dashboard name.
pub fn safety_mode_from_name(name: &str) -> Option<SafetyMode> {
    (1..=13)
        .filter_map(SafetyMode::from_code)
        .find(|m| safety_mode_name(*m) == name)
}

/// Program state as `programState` reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgramRun {
    /// `STOPPED`.
    Stopped,
    /// `PLAYING`.
    Playing,
    /// `PAUSED`.
    Paused,
}

/// `programState`'s answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProgramState {
    /// Stopped, playing or paused.
    pub run: ProgramRun,
    /// The program's file name, or `<unnamed>`.
    pub name: String,
}

/// A dashboard connection.
#[derive(Debug)]
pub struct DashboardClient {
    reader: BufReader<OwnedReadHalf>,
    writer: OwnedWriteHalf,
    peer: String,
    reply_timeout: Duration,
}

impl DashboardClient {
    /// Connects and checks the greeting. `timeout` bounds the connect and each reply.
    pub async fn connect(addr: &str, timeout: Duration) -> Result<Self, UrError> {
        let peer = addr.to_string();
        let stream = match tokio::time::timeout(timeout, TcpStream::connect(addr)).await {
            Ok(Ok(s)) => s,
            Ok(Err(source)) => return Err(UrError::Connect { peer, source }),
            Err(_) => {
                return Err(UrError::Timeout {
                    peer,
                    waiting_for: "TCP connect".into(),
                    after: timeout,
                });
            }
        };
        let (read, writer) = stream.into_split();
        let mut me = Self {
            reader: BufReader::new(read),
            writer,
            peer,
            reply_timeout: timeout,
        };
        let greeting = me.read_line("the greeting").await?;
        if greeting != GREETING {
            return Err(UrError::Protocol {
                peer: me.peer.clone(),
                what: format!("dashboard greeting '{greeting}', expected '{GREETING}'"),
            });
        }
        Ok(me)
    }

    async fn read_line(&mut self, waiting_for: &str) -> Result<String, UrError> {
        let mut line = String::new();
        let read = tokio::time::timeout(self.reply_timeout, self.reader.read_line(&mut line)).await;
        match read {
            Err(_) => Err(UrError::Timeout {
                peer: self.peer.clone(),
                waiting_for: waiting_for.to_string(),
                after: self.reply_timeout,
            }),
            Ok(Err(source)) => Err(UrError::Io {
                peer: self.peer.clone(),
                source,
            }),
            Ok(Ok(0)) => Err(UrError::Closed {
                peer: self.peer.clone(),
            }),
            Ok(Ok(_)) => Ok(line.trim_end_matches(['\n', '\r']).to_string()),
        }
    }

    /// Sends one command line and returns the reply line, unchecked.
    pub async fn command(&mut self, command: &str) -> Result<String, UrError> {
        if command.contains(['\n', '\r']) {
            return Err(UrError::BadValue {
                what: "dashboard command".into(),
                reason: format!("'{}' contains a line break", command.escape_debug()),
            });
        }
        let line = format!("{command}\n");
        self.writer
            .write_all(line.as_bytes())
            .await
            .map_err(|source| UrError::Io {
                peer: self.peer.clone(),
                source,
            })?;
        self.read_line(&format!("reply to '{command}'")).await
    }

    fn bad_reply(&self, command: &str, reply: String) -> UrError {
        if reply == LOCAL_MODE_REFUSAL {
            UrError::NotInRemoteControl {
                peer: self.peer.clone(),
                command: command.to_string(),
                reply,
            }
        } else {
            UrError::DashboardReply {
                peer: self.peer.clone(),
                command: command.to_string(),
                reply,
            }
        }
    }

    async fn expect(&mut self, command: &str, ok: impl Fn(&str) -> bool) -> Result<String, UrError> {
        let reply = self.command(command).await?;
        if ok(&reply) {
            Ok(reply)
        } else {
            Err(self.bad_reply(command, reply))
        }
    }

    async fn expect_exact(&mut self, command: &str, want: &str) -> Result<(), UrError> {
        self.expect(command, |r| r == want).await.map(|_| ())
    }

    async fn query_after(&mut self, command: &str, prefix: &str) -> Result<String, UrError> {
        let reply = self.expect(command, |r| r.starts_with(prefix)).await?;
        Ok(reply.get(prefix.len()..).unwrap_or_default().trim().to_string())
    }

    /// `power on`.
    pub async fn power_on(&mut self) -> Result<(), UrError> {
        self.expect_exact("power on", "Powering on").await
    }

    /// `power off`.
    pub async fn power_off(&mut self) -> Result<(), UrError> {
        self.expect_exact("power off", "Powering off").await
    }

    /// `brake release`.
    pub async fn brake_release(&mut self) -> Result<(), UrError> {
        self.expect_exact("brake release", "Brake releasing").await
    }

    /// `play`: starts the loaded program.
    pub async fn play(&mut self) -> Result<(), UrError> {
        self.expect_exact("play", "Starting program").await
    }

    /// `stop`: stops the running program.
    pub async fn stop(&mut self) -> Result<(), UrError> {
        self.expect_exact("stop", "Stopped").await
    }

    /// `pause`.
    pub async fn pause(&mut self) -> Result<(), UrError> {
        self.expect_exact("pause", "Pausing program").await
    }

    /// `load <program>`: returns the path the controller loaded.
    pub async fn load(&mut self, program: &str) -> Result<String, UrError> {
        self.query_after(&format!("load {program}"), "Loading program:")
            .await
    }

    /// `get loaded program`: `None` when none is loaded.
    pub async fn loaded_program(&mut self) -> Result<Option<String>, UrError> {
        let reply = self
            .expect("get loaded program", |r| {
                r.starts_with("Loaded program:") || r == "No program loaded"
            })
            .await?;
        Ok(reply
            .strip_prefix("Loaded program:")
            .map(|p| p.trim().to_string()))
    }

    /// `robotmode`.
    pub async fn robot_mode(&mut self) -> Result<RobotMode, UrError> {
        let name = self.query_after("robotmode", "Robotmode:").await?;
        robot_mode_from_name(&name).ok_or_else(|| self.bad_reply("robotmode", format!("Robotmode: {name}")))
    }

    /// `safetymode`.
    pub async fn safety_mode(&mut self) -> Result<SafetyMode, UrError> {
        let name = self.query_after("safetymode", "Safetymode:").await?;
        safety_mode_from_name(&name)
            .ok_or_else(|| self.bad_reply("safetymode", format!("Safetymode: {name}")))
    }

    /// `safetystatus` (5.4+).
    pub async fn safety_status(&mut self) -> Result<SafetyMode, UrError> {
        let name = self.query_after("safetystatus", "Safetystatus:").await?;
        safety_mode_from_name(&name)
            .ok_or_else(|| self.bad_reply("safetystatus", format!("Safetystatus: {name}")))
    }

    /// `programState`.
    pub async fn program_state(&mut self) -> Result<ProgramState, UrError> {
        let reply = self.command("programState").await?;
        let (word, name) = reply.split_once(' ').unwrap_or((reply.as_str(), ""));
        let run = match word {
            "STOPPED" => ProgramRun::Stopped,
            "PLAYING" => ProgramRun::Playing,
            "PAUSED" => ProgramRun::Paused,
            _ => return Err(self.bad_reply("programState", reply)),
        };
        Ok(ProgramState {
            run,
            name: name.to_string(),
        })
    }

    /// `running`.
    pub async fn running(&mut self) -> Result<bool, UrError> {
        let reply = self.command("running").await?;
        match reply.as_str() {
            "Program running: true" => Ok(true),
            "Program running: false" => Ok(false),
            _ => Err(self.bad_reply("running", reply)),
        }
    }

    /// `unlock protective stop` (refused within 5 s of the stop).
    pub async fn unlock_protective_stop(&mut self) -> Result<(), UrError> {
        self.expect_exact("unlock protective stop", "Protective stop releasing")
            .await
    }

    /// `close safety popup`.
    pub async fn close_safety_popup(&mut self) -> Result<(), UrError> {
        self.expect_exact("close safety popup", "closing safety popup")
            .await
    }

    /// `is in remote control` (5.6+).
    pub async fn is_in_remote_control(&mut self) -> Result<bool, UrError> {
        let reply = self.command("is in remote control").await?;
        match reply.as_str() {
            "true" => Ok(true),
            "false" => Ok(false),
            _ => Err(self.bad_reply("is in remote control", reply)),
        }
    }

    /// `PolyscopeVersion`: the version number part, e.g. `5.11.1.108318`.
    pub async fn polyscope_version(&mut self) -> Result<String, UrError> {
        let reply = self
            .expect("PolyscopeVersion", |r| r.starts_with("URSoftware "))
            .await?;
        let rest = reply.get("URSoftware ".len()..).unwrap_or_default();
        Ok(rest.split_whitespace().next().unwrap_or_default().to_string())
    }

    /// `get serial number` (digits).
    pub async fn serial_number(&mut self) -> Result<String, UrError> {
        self.expect("get serial number", |r| {
            !r.is_empty() && r.bytes().all(|b| b.is_ascii_digit())
        })
        .await
    }

    /// `quit`: the server answers `Disconnected` and closes.
    pub async fn quit(mut self) -> Result<(), UrError> {
        self.expect_exact("quit", "Disconnected").await
    }
}
