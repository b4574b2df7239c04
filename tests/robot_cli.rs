//! `pickcell robot` against the simulated controller over loopback sockets: a move inside the
//! safety limits runs; a move outside the workspace box or above the speed cap is refused before
//! anything is sent, and the arm stays where it was.

use std::process::{Command, Output};

use pickcell_ur::sim::{SimConfig, SimController};

fn robot(sim: &SimController, args: &[&str]) -> Output {
    let a = sim.addresses();
    Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["robot", "--host", "127.0.0.1"])
        .args(["--rtde-port", &a.rtde.port().to_string()])
        .args(["--dashboard-port", &a.dashboard.port().to_string()])
        .args(["--script-port", &a.secondary.port().to_string()])
        .args(args)
        .output()
        .expect("pickcell runs")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Runs `pickcell robot [lead...] words... -- v0 .. v5` (the values after `--`, so negative
/// numbers are not taken for options).
fn robot_move(sim: &SimController, words: &[&str], values: &[f64; 6]) -> Output {
    let args: Vec<String> = words
        .iter()
        .map(|s| s.to_string())
        .chain(std::iter::once("--".to_string()))
        .chain(values.iter().map(|v| v.to_string()))
        .collect();
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    tokio::task::block_in_place(|| robot(sim, &refs))
}

fn max_joint_change(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_moves_pass_the_safety_limits_of_the_config() {
    let sim = SimController::spawn(SimConfig::default().running())
        .await
        .expect("simulator starts");
    let start_q = sim.state().q;

    // Inside every limit: runs to the target.
    let target = [0.1, -1.4, 1.4, -1.6, -1.57, 0.0];
    let o = robot_move(&sim, &["move-j", "--speed", "0.8"], &target);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        max_joint_change(&sim.state().q, &target) < 1e-3,
        "arm at {:?}",
        sim.state().q
    );

    // Above the embedded config's joint speed cap (1.5 rad/s): refused, nothing moves.
    let before = sim.state().q;
    let o = robot_move(&sim, &["move-j", "--speed", "3.0"], &start_q);
    assert!(
        !o.status.success(),
        "a move above the speed cap ran: {}",
        text(&o)
    );
    assert!(text(&o).to_lowercase().contains("speed"), "{}", text(&o));
    assert!(max_joint_change(&sim.state().q, &before) < 1e-6, "the arm moved");

    // 5 cm along x from where the TCP is, with a config whose workspace box ends 2 cm past
    // it: refused, nothing moves.
    let dh = pickcell_ur::kinematics::DhParams::UR5E;
    let tcp =
        pickcell_ur::kinematics::isometry_to_pose_vector(&pickcell_ur::kinematics::forward(&dh, &before));
    let dir = std::env::temp_dir().join(format!("pickcell-robot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let small = dir.join("small.toml");
    let box_line = format!(
        "workspace = {{ min_m = [{:.4}, {:.4}, {:.4}], max_m = [{:.4}, {:.4}, {:.4}] }}",
        tcp[0] - 0.3,
        tcp[1] - 0.3,
        tcp[2] - 0.3,
        tcp[0] + 0.02,
        tcp[1] + 0.3,
        tcp[2] + 0.3
    );
    let text_cfg = pickcell::config::EMBEDDED_DEFAULT.replace(
        "workspace = { min_m = [-0.85, -0.85, -0.05], max_m = [0.85, 0.85, 1.0] }",
        &box_line,
    );
    assert!(text_cfg.contains(&box_line));
    std::fs::write(&small, text_cfg).expect("write");
    let mut target = tcp;
    target[0] += 0.05;
    let small_path = small.to_str().expect("utf-8");
    let o = robot_move(
        &sim,
        &["--config", small_path, "move-l", "--speed", "0.1"],
        &target,
    );
    assert!(
        !o.status.success(),
        "a move out of the workspace ran: {}",
        text(&o)
    );
    assert!(text(&o).to_lowercase().contains("workspace"), "{}", text(&o));
    assert!(max_joint_change(&sim.state().q, &before) < 1e-6, "the arm moved");
    // The same move inside the default box runs.
    let o = robot_move(&sim, &["move-l", "--speed", "0.1"], &target);
    assert!(o.status.success(), "{}", text(&o));

    // A bad config stops before anything connects.
    let bad = dir.join("cell.toml");
    std::fs::write(
        &bad,
        pickcell::config::EMBEDDED_DEFAULT.replace("max_state_age_s = 0.1", "max_state_age_s = -1"),
    )
    .expect("write");
    let bad_path = bad.to_str().expect("utf-8");
    let o = robot_move(&sim, &["--config", bad_path, "move-j"], &start_q);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("safety.max_state_age_s") && text(&o).contains("cell.toml"),
        "{}",
        text(&o)
    );
    sim.shutdown().await;
}
