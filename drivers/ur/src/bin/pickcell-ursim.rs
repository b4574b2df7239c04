//! `pickcell-ursim`: the simulated UR controller (RTDE, dashboard and script ports on loopback).
//!
//! ```text
//! pickcell-ursim --host 127.0.0.1 [--rtde-port 30004] [--dashboard-port 29999] [--duration-s 60]
//!                [--model ur5e] [--powered] [--local] [--fault protective-stop@2.5] [--fault stall:1@3]
//!                [--in-use input_int_register_24] [--stop-region xmin,ymin,zmin,xmax,ymax,zmax]
//! ```

use std::net::IpAddr;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use pickcell_ur::kinematics::DhParams;
use pickcell_ur::rtde::ControllerVersion;
use pickcell_ur::sim::{Region, ScheduledFault, SimConfig, SimController};

/// The simulated UR controller.
#[derive(Debug, Parser)]
#[command(
    name = "pickcell-ursim",
    version,
    about = "Simulated UR controller on loopback: RTDE, dashboard, script ports"
)]
struct Args {
    /// Loopback address to serve on (127.0.0.0/8).
    #[arg(long, default_value = "127.0.0.1")]
    host: IpAddr,
    /// RTDE port.
    #[arg(long, default_value_t = 30004)]
    rtde_port: u16,
    /// Dashboard port.
    #[arg(long, default_value_t = 29999)]
    dashboard_port: u16,
    /// Primary interface port.
    #[arg(long, default_value_t = 30001)]
    primary_port: u16,
    /// Secondary interface port.
    #[arg(long, default_value_t = 30002)]
    secondary_port: u16,
    /// Real-time interface port.
    #[arg(long, default_value_t = 30003)]
    realtime_port: u16,
    /// Robotiq URCap socket port (0: none).
    #[arg(long, default_value_t = 63352)]
    robotiq_port: u16,
    /// Stop after this many seconds.
    #[arg(long)]
    duration_s: Option<f64>,
    /// Arm model (ur3, ur3e, ur5, ur5e, ur10, ur10e, ur16e); CB3 models run at 125 Hz.
    #[arg(long, default_value = "ur5e")]
    model: String,
    /// Start powered with brakes released (RUNNING) instead of POWER_OFF.
    #[arg(long)]
    powered: bool,
    /// Start in Local control.
    #[arg(long)]
    local: bool,
    /// Seconds after a protective stop before it may be unlocked.
    #[arg(long, default_value_t = 5.0)]
    unlock_delay_s: f64,
    /// A fault at a controller time: protective-stop@T, estop@T, drop@T, stall:SECONDS@T, local@T, remote@T.
    #[arg(long = "fault")]
    faults: Vec<ScheduledFault>,
    /// An input field a fieldbus owns (answers IN_USE).
    #[arg(long = "in-use")]
    in_use: Vec<String>,
    /// Protective stop when the TCP enters this box: xmin,ymin,zmin,xmax,ymax,zmax (metres, base frame).
    #[arg(long)]
    stop_region: Option<String>,
}

fn parse_region(text: &str) -> anyhow::Result<Region> {
    let v: Vec<f64> = text
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--stop-region '{text}': six numbers expected"))?;
    let [x0, y0, z0, x1, y1, z1] = v[..] else {
        anyhow::bail!("--stop-region '{text}': six numbers expected, got {}", v.len());
    };
    Ok(Region {
        min_m: [x0, y0, z0],
        max_m: [x1, y1, z1],
    })
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let dh = DhParams::by_name(&args.model).with_context(|| format!("--model '{}': unknown", args.model))?;
    let cb3 = !args.model.to_ascii_lowercase().ends_with('e');
    let mut config = SimConfig::default().standard_ports(args.host);
    config.rtde_port = args.rtde_port;
    config.dashboard_port = args.dashboard_port;
    config.primary_port = args.primary_port;
    config.secondary_port = args.secondary_port;
    config.realtime_port = args.realtime_port;
    config.robotiq_port = (args.robotiq_port != 0).then_some(args.robotiq_port);
    config.dh = dh;
    config.model_name = args.model.to_ascii_uppercase().trim_end_matches('E').to_string();
    if cb3 {
        config.version = ControllerVersion {
            major: 3,
            minor: 15,
            bugfix: 7,
            build: 106_331,
        };
    }
    if args.powered {
        config = config.running();
    }
    config.remote_control = !args.local;
    anyhow::ensure!(
        args.unlock_delay_s.is_finite() && args.unlock_delay_s >= 0.0,
        "--unlock-delay-s must be a non-negative number"
    );
    config.unlock_delay = Duration::from_secs_f64(args.unlock_delay_s);
    config.faults = args.faults;
    config.in_use_fields = args.in_use;
    config.stop_region = args.stop_region.as_deref().map(parse_region).transpose()?;
    if let Some(d) = args.duration_s {
        anyhow::ensure!(d.is_finite() && d > 0.0, "--duration-s must be a positive number");
        config.duration = Some(Duration::from_secs_f64(d));
    }
    let sim = SimController::spawn(config)
        .await
        .context("starting the simulated controller")?;
    let a = sim.addresses();
    tracing::info!(rtde = %a.rtde, dashboard = %a.dashboard, primary = %a.primary, secondary = %a.secondary, realtime = %a.realtime, robotiq = ?a.robotiq, "pickcell-ursim ready");
    tokio::select! {
        _ = sim.wait() => {}
        _ = tokio::signal::ctrl_c() => tracing::info!("interrupted"),
    }
    sim.shutdown().await;
    Ok(())
}
