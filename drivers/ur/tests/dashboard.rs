//! The dashboard client against the simulator's dashboard server (every command, state across
//! connections, Local mode) and against a server that answers the wrong lines.

mod common;

use std::time::Duration;

use common::{eventually, running_sim, sim_with};
use pickcell_ur::arm::{RobotMode, SafetyMode};
use pickcell_ur::dashboard::{DashboardClient, ProgramRun};
use pickcell_ur::error::UrError;
use pickcell_ur::sim::SimConfig;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpListener;

const T: Duration = Duration::from_secs(2);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn power_on_brake_release_and_program_lifecycle() {
    let sim = sim_with(SimConfig::default()).await;
    let addr = sim.addresses().dashboard.to_string();
    let mut d = DashboardClient::connect(&addr, T).await.expect("greeting");
    assert_eq!(d.robot_mode().await.expect("mode"), RobotMode::PowerOff);
    // A program cannot play while the arm is off.
    assert_eq!(
        d.load("pickcell.urp").await.expect("loads"),
        "/programs/pickcell.urp"
    );
    match d.play().await {
        Err(UrError::DashboardReply { reply, .. }) => assert_eq!(reply, "Failed to execute: play"),
        other => panic!("play with the arm off: {other:?}"),
    }
    d.power_on().await.expect("power on");
    assert!(
        eventually(T, || sim.state().robot_mode == RobotMode::Idle).await,
        "boots to IDLE"
    );
    assert_eq!(d.robot_mode().await.expect("mode"), RobotMode::Idle);
    d.brake_release().await.expect("brakes");
    assert_eq!(d.robot_mode().await.expect("mode"), RobotMode::Running);
    assert_eq!(
        d.loaded_program().await.expect("loaded"),
        Some("/programs/pickcell.urp".into())
    );
    d.play().await.expect("play");
    assert!(d.running().await.expect("running"));
    let state = d.program_state().await.expect("state");
    assert_eq!(
        (state.run, state.name.as_str()),
        (ProgramRun::Playing, "pickcell.urp")
    );
    d.pause().await.expect("pause");
    assert_eq!(d.program_state().await.expect("state").run, ProgramRun::Paused);
    // State lives in the controller, not the connection.
    let mut other = DashboardClient::connect(&addr, T)
        .await
        .expect("second connection");
    assert_eq!(
        other.program_state().await.expect("state").run,
        ProgramRun::Paused
    );
    other.stop().await.expect("stop");
    assert_eq!(d.program_state().await.expect("state").run, ProgramRun::Stopped);
    assert!(!d.running().await.expect("running"));
    match d.load("missing.urp").await {
        Err(UrError::DashboardReply { reply, .. }) => assert_eq!(reply, "File not found: missing.urp"),
        other => panic!("{other:?}"),
    }
    d.power_off().await.expect("power off");
    assert_eq!(d.robot_mode().await.expect("mode"), RobotMode::PowerOff);
    d.quit().await.expect("quit");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn safety_queries_and_protective_stop_unlock() {
    let sim = running_sim().await;
    let mut d = DashboardClient::connect(&sim.addresses().dashboard.to_string(), T)
        .await
        .expect("greeting");
    assert_eq!(d.safety_mode().await.expect("mode"), SafetyMode::Normal);
    assert_eq!(d.safety_status().await.expect("status"), SafetyMode::Normal);
    sim.protective_stop();
    assert_eq!(d.safety_mode().await.expect("mode"), SafetyMode::ProtectiveStop);
    assert_eq!(
        d.safety_status().await.expect("status"),
        SafetyMode::ProtectiveStop
    );
    // Too early (the sim's unlock delay is 200 ms here, 5 s on a robot).
    match d.unlock_protective_stop().await {
        Err(UrError::DashboardReply { reply, .. }) => {
            assert!(reply.starts_with("Cannot unlock protective stop"), "{reply}")
        }
        other => panic!("{other:?}"),
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    d.unlock_protective_stop().await.expect("unlock");
    d.close_safety_popup().await.expect("popup");
    assert_eq!(d.safety_mode().await.expect("mode"), SafetyMode::Normal);
    sim.emergency_stop();
    assert_eq!(
        d.safety_mode().await.expect("mode"),
        SafetyMode::RobotEmergencyStop
    );
    assert_eq!(d.robot_mode().await.expect("mode"), RobotMode::PowerOff);
    assert!(
        matches!(d.power_on().await, Err(UrError::DashboardReply { .. })),
        "no power during an e-stop"
    );
    sim.release_emergency_stop();
    d.power_on().await.expect("power on after release");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn local_mode_refuses_state_changes_until_reconnect() {
    let sim = running_sim().await;
    let addr = sim.addresses().dashboard.to_string();
    sim.set_remote_control(false);
    let mut d = DashboardClient::connect(&addr, T).await.expect("greeting");
    assert!(!d.is_in_remote_control().await.expect("query works in Local"));
    for result in [
        d.power_off().await,
        d.play().await,
        d.stop().await,
        d.unlock_protective_stop().await,
    ] {
        match result {
            Err(e @ UrError::NotInRemoteControl { .. }) => {
                assert!(e.to_string().contains("Remote Control mode"), "{e}")
            }
            other => panic!("expected a Local-mode refusal, got {other:?}"),
        }
    }
    assert_eq!(sim.state().robot_mode, RobotMode::Running, "nothing changed");
    // Switching to Remote does not help this connection: it was opened in Local.
    sim.set_remote_control(true);
    assert!(d.is_in_remote_control().await.expect("query"));
    assert!(matches!(
        d.power_off().await,
        Err(UrError::NotInRemoteControl { .. })
    ));
    let mut fresh = DashboardClient::connect(&addr, T).await.expect("reconnect");
    fresh.power_off().await.expect("allowed after reconnecting");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn version_serial_and_unknown_commands() {
    let sim = running_sim().await;
    let mut d = DashboardClient::connect(&sim.addresses().dashboard.to_string(), T)
        .await
        .expect("greeting");
    assert_eq!(d.polyscope_version().await.expect("version"), "5.11.1.108318");
    assert_eq!(d.serial_number().await.expect("serial"), "20185500020");
    assert_eq!(
        d.command("PROGRAMSTATE").await.expect("case-insensitive"),
        "STOPPED <unnamed>"
    );
    assert_eq!(
        d.command("frobnicate").await.expect("reply"),
        "could not understand: 'frobnicate'"
    );
    assert!(matches!(
        d.command("power on\nplay").await,
        Err(UrError::BadValue { .. })
    ));
}

/// A server that greets (or not) and answers every command with `reply`.
async fn wrong_server(greeting: &'static str, reply: &'static str) -> String {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr").to_string();
    tokio::spawn(async move {
        let Ok((s, _)) = listener.accept().await else {
            return;
        };
        let (r, mut w) = s.into_split();
        let _ = w.write_all(greeting.as_bytes()).await;
        let mut lines = BufReader::new(r).lines();
        while let Ok(Some(_)) = lines.next_line().await {
            if w.write_all(reply.as_bytes()).await.is_err() {
                return;
            }
        }
    });
    addr
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_reply_lines_are_errors_carrying_the_text() {
    let addr = wrong_server(
        "Connected: Universal Robots Dashboard Server\n",
        "Robotmode: FLYING\n",
    )
    .await;
    let mut d = DashboardClient::connect(&addr, T).await.expect("greeting");
    match d.robot_mode().await {
        Err(UrError::DashboardReply { command, reply, .. }) => {
            assert_eq!(
                (command.as_str(), reply.as_str()),
                ("robotmode", "Robotmode: FLYING")
            );
        }
        other => panic!("{other:?}"),
    }
    match d.play().await {
        Err(UrError::DashboardReply { reply, .. }) => assert_eq!(reply, "Robotmode: FLYING"),
        other => panic!("{other:?}"),
    }
    // Anything but exactly "Stopped" is an error (ur_rtde compares whole lines too).
    let addr = wrong_server("Connected: Universal Robots Dashboard Server\n", "Stopped.\n").await;
    let mut d = DashboardClient::connect(&addr, T).await.expect("greeting");
    assert!(matches!(d.stop().await, Err(UrError::DashboardReply { .. })));
    assert!(matches!(
        d.is_in_remote_control().await,
        Err(UrError::DashboardReply { .. })
    ));
    let addr = wrong_server("Hello\n", "x\n").await;
    match DashboardClient::connect(&addr, T).await {
        Err(UrError::Protocol { what, .. }) => assert!(what.contains("'Hello'"), "{what}"),
        other => panic!("{other:?}"),
    }
    let addr = wrong_server("", "").await;
    match DashboardClient::connect(&addr, Duration::from_millis(200)).await {
        Err(UrError::Timeout { waiting_for, .. }) => assert_eq!(waiting_for, "the greeting"),
        other => panic!("{other:?}"),
    }
}
