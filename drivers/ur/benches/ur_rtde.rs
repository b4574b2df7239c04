//! Benchmarks of the UR stack over real loopback sockets against the simulated controller
//! (`harness = false`; run with `cargo bench -p pickcell-ur --bench ur_rtde -- [--quick]`):
//!
//! - `rtde_receive`: a 500 Hz output stream for 600 s (`--quick`: 10 s), counting dropped
//!   packages (gaps in the controller timestamps), late packages (arriving more than two periods
//!   after the previous one), the worst gap, and how far the controller clock fell behind the
//!   wall clock.
//! - `command_to_motion_start`: `RtdeArm::move_j` until the RTDE stream reports the joints
//!   moving (command register → program → motion → back), 100 trials (`--quick`: 20).
//!
//! `--addr HOST` measures a controller on HOST's standard ports instead (for example
//! `pickcell-ursim --host 127.0.0.12 --powered` in its own process, under `chrt -f`).
//!
//! Prints one `name: value unit` line per figure, for BENCHMARKS.md.

use std::time::{Duration, Instant};

use pickcell_ur::arm::{Arm, MotionParams};
use pickcell_ur::control::{RtdeArm, RtdeArmConfig};
use pickcell_ur::rtde::RtdeConnection;
use pickcell_ur::sim::{SimConfig, SimController};

/// The simulator in this process, or `None` with `--addr HOST` (a controller, or
/// `pickcell-ursim --powered` in its own process, on the standard ports of HOST).
async fn controller(external: Option<&str>) -> anyhow::Result<(Option<SimController>, String, u16, u16)> {
    Ok(match external {
        Some(host) => (None, host.to_string(), 30004, 30002),
        None => {
            let sim = SimController::spawn(SimConfig::default().running()).await?;
            let a = sim.addresses();
            (
                Some(sim),
                a.rtde.ip().to_string(),
                a.rtde.port(),
                a.secondary.port(),
            )
        }
    })
}

async fn rtde_receive(duration: Duration, external: Option<&str>) -> anyhow::Result<()> {
    let (sim, host, rtde_port, _) = controller(external).await?;
    let addr = format!("{host}:{rtde_port}");
    let mut conn = RtdeConnection::connect(&addr, Duration::from_secs(1), Duration::from_secs(1)).await?;
    conn.negotiate_protocol_version().await?;
    let version = conn.controller_version().await?;
    let names: Vec<String> = [
        "timestamp",
        "actual_q",
        "actual_qd",
        "actual_TCP_pose",
        "robot_mode",
        "safety_status_bits",
        "runtime_state",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let rate = version.max_frequency_hz();
    conn.setup_outputs(rate, &names).await?;
    conn.start().await?;
    let period = 1.0 / rate;
    let first = conn.recv_data(Duration::from_secs(1)).await?;
    let (t0_wall, ts0) = (first.received_at, first.timestamp().unwrap_or_default());
    let (mut last_wall, mut last_ts) = (t0_wall, ts0);
    let (mut received, mut dropped, mut late) = (1u64, 0u64, 0u64);
    let mut worst_gap = Duration::ZERO;
    let mut gaps_us: Vec<u32> = Vec::new();
    let end = Instant::now() + duration;
    while Instant::now() < end {
        let d = conn.recv_data(Duration::from_secs(1)).await?;
        let ts = d.timestamp().unwrap_or_default();
        let steps = ((ts - last_ts) / period).round() as i64;
        if steps > 1 {
            dropped += (steps - 1) as u64;
        }
        let gap = d.received_at.saturating_duration_since(last_wall);
        if gap.as_secs_f64() > 2.0 * period {
            late += 1;
        }
        worst_gap = worst_gap.max(gap);
        gaps_us.push(u32::try_from(gap.as_micros()).unwrap_or(u32::MAX));
        received += 1;
        last_wall = d.received_at;
        last_ts = ts;
    }
    let wall = last_wall.saturating_duration_since(t0_wall).as_secs_f64();
    let controller = last_ts - ts0;
    gaps_us.sort_unstable();
    let pct = |p: f64| {
        gaps_us
            .get(((gaps_us.len() as f64 - 1.0) * p) as usize)
            .copied()
            .unwrap_or(0)
    };
    println!("rtde_receive.rate_hz: {rate}");
    println!("rtde_receive.duration_s: {wall:.1}");
    println!("rtde_receive.received: {received}");
    println!("rtde_receive.expected_by_wall_clock: {:.0}", wall * rate + 1.0);
    println!("rtde_receive.dropped (timestamp gaps): {dropped}");
    println!("rtde_receive.late (gap > 2 periods): {late}");
    println!("rtde_receive.gap_p50_us: {}", pct(0.5));
    println!("rtde_receive.gap_p99_us: {}", pct(0.99));
    println!("rtde_receive.gap_p99_9_us: {}", pct(0.999));
    println!("rtde_receive.worst_gap_ms: {:.3}", worst_gap.as_secs_f64() * 1e3);
    println!(
        "rtde_receive.controller_clock_behind_wall_ms: {:.1}",
        (wall - controller) * 1e3
    );
    if let Some(sim) = sim {
        sim.shutdown().await;
    }
    Ok(())
}

async fn command_to_motion_start(trials: usize, external: Option<&str>) -> anyhow::Result<()> {
    let (_sim, host, rtde_port, script_port) = controller(external).await?;
    let mut cfg = RtdeArmConfig::new(host);
    cfg.rtde_port = rtde_port;
    cfg.script_port = script_port;
    let arm = RtdeArm::connect(cfg).await?;
    let mut watch = arm.rtde().subscribe();
    let home = arm.state()?.actual_q;
    let params = MotionParams {
        speed: 1.0,
        acceleration: 10.0,
        blend_m: 0.0,
    };
    let mut latencies = Vec::with_capacity(trials);
    for i in 0..trials {
        let mut target = home;
        target[0] += if i % 2 == 0 { 0.05 } else { 0.0 };
        let sent = Instant::now();
        let handle = arm.move_j(target, params)?;
        let started = loop {
            watch.changed().await?;
            let moving = watch
                .borrow_and_update()
                .as_ref()
                .and_then(|d| d.vector6d("actual_qd"))
                .is_some_and(|qd| qd.iter().any(|v| v.abs() > 0.0));
            if moving {
                break Instant::now();
            }
            anyhow::ensure!(
                sent.elapsed() < Duration::from_secs(2),
                "motion {i} did not start"
            );
        };
        latencies.push(started.duration_since(sent));
        handle.wait_timeout(Duration::from_secs(5)).await?;
    }
    latencies.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!("command_to_motion_start.trials: {trials}");
    println!(
        "command_to_motion_start.p50_ms: {:.2}",
        ms(latencies[latencies.len() / 2])
    );
    println!(
        "command_to_motion_start.p95_ms: {:.2}",
        ms(latencies[latencies.len() * 95 / 100])
    );
    println!(
        "command_to_motion_start.max_ms: {:.2}",
        ms(latencies[latencies.len() - 1])
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let external = args
        .iter()
        .position(|a| a == "--addr")
        .and_then(|i| args.get(i + 1))
        .cloned();
    let only = args
        .iter()
        .enumerate()
        .skip(1)
        .find(|(i, a)| !a.starts_with("--") && args.get(i - 1).is_none_or(|p| p != "--addr"))
        .map(|(_, a)| a.clone());
    let external = external.as_deref();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        if only.as_deref().is_none_or(|o| "rtde_receive".contains(o)) {
            rtde_receive(Duration::from_secs(if quick { 10 } else { 600 }), external).await?;
        }
        if only
            .as_deref()
            .is_none_or(|o| "command_to_motion_start".contains(o))
        {
            command_to_motion_start(if quick { 20 } else { 100 }, external).await?;
        }
        Ok(())
    })
}
