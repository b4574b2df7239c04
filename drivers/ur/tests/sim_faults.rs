//! The simulator's fault injection in its config and CLI forms, its duration bound and
//! loopback-only rule, and `RtdeArm` living through a dropped connection.

mod common;

use std::net::{IpAddr, Ipv4Addr};
use std::process::Command;
use std::time::{Duration, Instant};

use common::{eventually, running_sim, sim_with};
use pickcell_ur::arm::{Arm, MotionParams, SafetyMode};
use pickcell_ur::control::{RtdeArm, RtdeArmConfig};
use pickcell_ur::sim::{Fault, ScheduledFault, SimConfig, SimController};

#[test]
fn fault_strings_parse_and_bad_ones_say_why() {
    assert_eq!(
        "protective-stop@2.5".parse(),
        Ok(ScheduledFault {
            at_s: 2.5,
            fault: Fault::ProtectiveStop
        })
    );
    assert_eq!(
        "stall:1.5@3".parse(),
        Ok(ScheduledFault {
            at_s: 3.0,
            fault: Fault::StallStream {
                duration: Duration::from_millis(1500)
            }
        })
    );
    assert_eq!(
        "estop@0".parse::<ScheduledFault>().map(|f| f.fault),
        Ok(Fault::EmergencyStop)
    );
    assert!("estop".parse::<ScheduledFault>().is_err_and(|e| e.contains("@")));
    assert!(
        "melt@1"
            .parse::<ScheduledFault>()
            .is_err_and(|e| e.contains("unknown fault 'melt'"))
    );
    assert!(
        "drop@-1"
            .parse::<ScheduledFault>()
            .is_err_and(|e| e.contains("'-1'"))
    );
    assert!("stall:x@1".parse::<ScheduledFault>().is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scheduled_protective_stop_happens_at_its_time() {
    let mut cfg = SimConfig::default().running();
    cfg.faults = vec!["protective-stop@0.3".parse().expect("fault")];
    let sim = sim_with(cfg).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(sim.state().safety_mode, SafetyMode::Normal);
    assert!(
        eventually(Duration::from_secs(2), || sim.state().safety_mode
            == SafetyMode::ProtectiveStop)
        .await
    );
    let t = sim.state().time_s;
    assert!(t >= 0.3, "at controller time {t}");
    // And through the handle.
    sim.schedule(ScheduledFault {
        at_s: t + 0.1,
        fault: Fault::EmergencyStop,
    });
    assert!(
        eventually(Duration::from_secs(2), || sim
            .state()
            .safety_mode
            .is_emergency_stop())
        .await
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_simulator_serves_loopback_only() {
    let cfg = SimConfig {
        host: IpAddr::V4(Ipv4Addr::UNSPECIFIED),
        ..SimConfig::default()
    };
    let err = SimController::spawn(cfg).await.expect_err("0.0.0.0 is refused");
    assert!(err.to_string().contains("not a loopback address"), "{err}");
    let cfg = SimConfig {
        host: IpAddr::V4(Ipv4Addr::new(127, 0, 0, 42)),
        ..SimConfig::default()
    };
    let sim = SimController::spawn(cfg).await.expect("any 127.0.0.N works");
    assert_eq!(
        sim.addresses().rtde.ip(),
        IpAddr::V4(Ipv4Addr::new(127, 0, 0, 42))
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rtde_arm_carries_on_after_a_dropped_connection() {
    let sim = running_sim().await;
    let a = sim.addresses();
    let mut cfg = RtdeArmConfig::new(a.rtde.ip().to_string());
    cfg.rtde_port = a.rtde.port();
    cfg.script_port = a.secondary.port();
    let arm = RtdeArm::connect(cfg).await.expect("arm");
    sim.drop_connections();
    assert!(
        eventually(Duration::from_secs(1), || arm.rtde().stats().reconnects >= 1).await,
        "reconnected"
    );
    assert_eq!(
        sim.state().runtime,
        pickcell_ur::sim::Runtime::Playing,
        "a short outage does not trip the watchdog"
    );
    let target = [0.1, -1.571, 1.571, -1.571, -1.571, 0.0];
    let params = MotionParams {
        speed: 1.0,
        acceleration: 8.0,
        blend_m: 0.0,
    };
    let done = arm
        .move_j(target, params)
        .expect("accepted")
        .wait_timeout(Duration::from_secs(3))
        .await;
    assert!(done.is_ok(), "{done:?}");
}

#[test]
fn the_binary_stops_after_its_duration_and_rejects_bad_flags() {
    let bin = env!("CARGO_BIN_EXE_pickcell-ursim");
    let start = Instant::now();
    let status = Command::new(bin)
        .args([
            "--host",
            "127.0.0.1",
            "--duration-s",
            "0.5",
            "--robotiq-port",
            "0",
        ])
        .args([
            "--rtde-port",
            "0",
            "--dashboard-port",
            "0",
            "--primary-port",
            "0",
            "--secondary-port",
            "0",
            "--realtime-port",
            "0",
        ])
        .args([
            "--fault",
            "protective-stop@0.2",
            "--in-use",
            "input_int_register_3",
            "--stop-region",
            "0,0,0,1,1,1",
        ])
        .stderr(std::process::Stdio::null())
        .status()
        .expect("runs");
    assert!(status.success());
    assert!(start.elapsed() < Duration::from_secs(10));
    let out = Command::new(bin)
        .args(["--fault", "melt@1"])
        .output()
        .expect("runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown fault 'melt'"));
    let out = Command::new(bin)
        .args(["--stop-region", "1,2,3", "--rtde-port", "0"])
        .output()
        .expect("runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("six numbers"));
}
