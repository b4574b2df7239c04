//! The simulator's dashboard server: the greeting, one reply line per command, commands
//! case-insensitive, controller state shared across connections. Local or Remote control is
//! decided when a connection opens, as on a real e-Series: after switching, reconnect.

use std::sync::Arc;

use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};

use super::state::{Program, Runtime};
use super::{Shared, SimState};
use crate::arm::{RobotMode, SafetyMode};
use crate::dashboard::{GREETING, LOCAL_MODE_REFUSAL, robot_mode_name, safety_mode_name};

pub(super) async fn serve(shared: Arc<Shared>, listener: TcpListener) {
    let mut shutdown = shared.shutdown.subscribe();
    loop {
        let accepted = tokio::select! {
            a = listener.accept() => a,
            _ = shutdown.changed() => return,
        };
        match accepted {
            Ok((stream, peer)) => {
                let shared = shared.clone();
                tokio::spawn(async move {
                    if let Err(e) = session(shared, stream).await {
                        tracing::debug!(%peer, error = %e, "dashboard session ended");
                    }
                });
            }
            Err(e) => tracing::warn!(error = %e, "dashboard accept failed"),
        }
    }
}

async fn session(shared: Arc<Shared>, stream: TcpStream) -> std::io::Result<()> {
    let remote = shared.state().remote_control;
    let (read, mut write) = stream.into_split();
    let mut lines = BufReader::new(read).lines();
    let mut drops = shared.drop_epoch.subscribe();
    let mut shutdown = shared.shutdown.subscribe();
    write.write_all(format!("{GREETING}\n").as_bytes()).await?;
    loop {
        let line = tokio::select! {
            l = lines.next_line() => l?,
            _ = drops.changed() => return Ok(()),
            _ = shutdown.changed() => return Ok(()),
        };
        let Some(line) = line else { return Ok(()) };
        let command = line.trim();
        if command.is_empty() {
            continue;
        }
        let (reply, quit) = answer(&shared, command, remote);
        write.write_all(format!("{reply}\n").as_bytes()).await?;
        if quit {
            return Ok(());
        }
    }
}

fn program_name(state: &SimState) -> String {
    match &state.program {
        Program::Urp(path) => path.rsplit('/').next().unwrap_or(path).to_string(),
        _ => "<unnamed>".into(),
    }
}

/// The reply line for one command, and whether the server closes afterwards.
fn answer(shared: &Shared, command: &str, remote_at_connect: bool) -> (String, bool) {
    let lower = command.to_ascii_lowercase();
    let (verb, arg) = match lower.split_once(' ') {
        Some((v, _))
            if !matches!(
                lower.as_str(),
                "power on"
                    | "power off"
                    | "brake release"
                    | "get loaded program"
                    | "unlock protective stop"
                    | "close safety popup"
                    | "close popup"
                    | "is in remote control"
                    | "get serial number"
                    | "get robot model"
                    | "restart safety"
                    | "get operational mode"
            ) =>
        {
            (
                v.to_string(),
                command.get(v.len()..).unwrap_or_default().trim().to_string(),
            )
        }
        _ => (lower.clone(), String::new()),
    };
    let changes_state = matches!(
        verb.as_str(),
        "power on"
            | "power off"
            | "brake release"
            | "play"
            | "stop"
            | "pause"
            | "load"
            | "unlock protective stop"
            | "close safety popup"
            | "shutdown"
            | "restart safety"
    );
    if changes_state && !remote_at_connect {
        return (LOCAL_MODE_REFUSAL.into(), false);
    }
    let cfg = &shared.config;
    let mut s = shared.state();
    let reply = match verb.as_str() {
        "power on" => {
            if s.safety_mode.is_emergency_stop() {
                "Failed to execute: power on".into()
            } else {
                if s.robot_mode == RobotMode::PowerOff {
                    s.robot_mode = RobotMode::PowerOn;
                    s.booted_at_s = Some(s.time_s + cfg.boot_time.as_secs_f64());
                }
                "Powering on".into()
            }
        }
        "power off" => {
            s.stop_program("power off");
            s.robot_mode = RobotMode::PowerOff;
            s.booted_at_s = None;
            "Powering off".into()
        }
        "brake release" => {
            if s.safety_mode.is_emergency_stop() {
                "Failed to execute: brake release".into()
            } else {
                if matches!(
                    s.robot_mode,
                    RobotMode::Idle | RobotMode::PowerOn | RobotMode::PowerOff
                ) {
                    s.robot_mode = RobotMode::Running;
                }
                "Brake releasing".into()
            }
        }
        "play" => {
            let can = s.robot_mode == RobotMode::Running && s.safety_mode == SafetyMode::Normal;
            match (&s.program, s.runtime) {
                (_, Runtime::Paused) if can => {
                    s.runtime = Runtime::Playing;
                    "Starting program".into()
                }
                (Program::Urp(_), Runtime::Stopped) if can => {
                    s.runtime = Runtime::Playing;
                    "Starting program".into()
                }
                _ => "Failed to execute: play".into(),
            }
        }
        "stop" => {
            s.stop_program("dashboard stop");
            "Stopped".into()
        }
        "pause" => {
            if s.runtime == Runtime::Playing {
                s.runtime = Runtime::Paused;
                s.stop_motion(3.0);
                "Pausing program".into()
            } else {
                "Failed to execute: pause".into()
            }
        }
        "load" => {
            let wanted = if arg.starts_with('/') {
                arg.clone()
            } else {
                format!("/programs/{arg}")
            };
            if cfg.programs.contains(&wanted) {
                s.stop_program("load");
                s.program = Program::Urp(wanted.clone());
                s.loaded_urp = Some(wanted.clone());
                format!("Loading program: {wanted}")
            } else {
                format!("File not found: {arg}")
            }
        }
        "get loaded program" => match &s.loaded_urp {
            Some(p) => format!("Loaded program: {p}"),
            None => "No program loaded".into(),
        },
        "programstate" => {
            let word = match s.runtime {
                Runtime::Stopped => "STOPPED",
                Runtime::Playing => "PLAYING",
                Runtime::Paused => "PAUSED",
            };
            format!("{word} {}", program_name(&s))
        }
        "running" => format!("Program running: {}", s.runtime == Runtime::Playing),
        "robotmode" => format!("Robotmode: {}", robot_mode_name(s.robot_mode)),
        "safetymode" => {
            // safetymode knows only the older names.
            let mode = match s.safety_mode {
                SafetyMode::AutomaticModeSafeguardStop | SafetyMode::SystemThreePositionEnablingStop => {
                    SafetyMode::SafeguardStop
                }
                m => m,
            };
            format!("Safetymode: {}", safety_mode_name(mode))
        }
        "safetystatus" => format!("Safetystatus: {}", safety_mode_name(s.safety_mode)),
        "unlock protective stop" => {
            let since = s.protective_stop_at_s.map(|t| s.time_s - t);
            match (s.safety_mode, since) {
                (SafetyMode::ProtectiveStop, Some(dt)) if dt < cfg.unlock_delay.as_secs_f64() => {
                    "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop before unlocking".into()
                }
                (SafetyMode::ProtectiveStop, _) => {
                    s.safety_mode = SafetyMode::Normal;
                    s.protective_stop_at_s = None;
                    "Protective stop releasing".into()
                }
                _ => "Protective stop releasing".into(),
            }
        }
        "close safety popup" => "closing safety popup".into(),
        "close popup" => "closing popup".into(),
        "popup" => "showing popup".into(),
        "restart safety" => {
            s.stop_program("restart safety");
            s.safety_mode = SafetyMode::Normal;
            s.robot_mode = RobotMode::PowerOff;
            "Restarting safety".into()
        }
        "is in remote control" => s.remote_control.to_string(),
        "polyscopeversion" => {
            let v = cfg.version;
            format!(
                "URSoftware {}.{}.{}.{} (Mar 22 2021)",
                v.major, v.minor, v.bugfix, v.build
            )
        }
        "version" => {
            let v = cfg.version;
            format!("{}.{}.{}.{}", v.major, v.minor, v.bugfix, v.build)
        }
        "get serial number" => cfg.serial_number.clone(),
        "get robot model" => cfg.model_name.clone(),
        "isprogramsaved" => format!("true {}", program_name(&s)),
        "addtolog" => "Added log message".into(),
        "get operational mode" => "NONE".into(),
        "getuserrole" => "NONE".into(),
        "setuserrole" => format!("Setting user role: {arg}"),
        "shutdown" => "Shutting down".into(),
        "quit" => return ("Disconnected".into(), true),
        _ => format!("could not understand: '{command}'"),
    };
    (reply, false)
}
