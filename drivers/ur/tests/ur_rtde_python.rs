//! Drives `pickcell-ursim` with SDU ur_rtde 1.6.5's Python bindings (`scripts/ur_rtde_check.py`):
//! receive, control moveJ/moveL/stopL and the dashboard client, each result asserted by the
//! script. The interpreter is `$PICKCELL_PYTHON` (default `python3`); without `ur_rtde`
//! installed the test says so and returns, unless `PICKCELL_REQUIRE_UR_RTDE=1` (CI), where
//! that is a failure.

use std::net::{Ipv4Addr, SocketAddr, TcpListener};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn python() -> String {
    std::env::var("PICKCELL_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn has_ur_rtde(python: &str) -> bool {
    Command::new(python)
        .args(["-c", "import rtde_control, rtde_receive, dashboard_client"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// A loopback address whose standard UR ports are free (ur_rtde cannot be told other ports).
fn free_loopback() -> Option<Ipv4Addr> {
    let start = 20 + (std::process::id() % 200) as u8;
    (0..30u8)
        .map(|i| Ipv4Addr::new(127, 0, 0, start.wrapping_add(i).max(2)))
        .find(|ip| {
            [30004u16, 29999, 30001, 30002, 30003]
                .iter()
                .all(|p| TcpListener::bind(SocketAddr::from((*ip, *p))).is_ok())
        })
}

#[test]
fn ur_rtde_1_6_5_drives_the_simulator() {
    let python = python();
    if !has_ur_rtde(&python) {
        assert!(
            std::env::var("PICKCELL_REQUIRE_UR_RTDE").as_deref() != Ok("1"),
            "PICKCELL_REQUIRE_UR_RTDE=1 but {python} cannot import ur_rtde (pip install ur-rtde==1.6.5)"
        );
        use std::io::Write;
        // Straight to stderr, past the harness capture, so a plain `cargo test` shows it.
        let _ = writeln!(
            std::io::stderr().lock(),
            "SKIPPED: {python} has no ur_rtde (pip install ur-rtde==1.6.5, or set PICKCELL_PYTHON)"
        );
        return;
    }
    let ip = free_loopback().expect("a loopback address with the UR ports free");
    let mut sim = Command::new(env!("CARGO_BIN_EXE_pickcell-ursim"))
        .args(["--host", &ip.to_string(), "--duration-s", "60"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("pickcell-ursim starts");
    let ready = Instant::now();
    while std::net::TcpStream::connect((ip, 29999)).is_err() {
        assert!(
            ready.elapsed() < Duration::from_secs(10),
            "pickcell-ursim did not listen"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../scripts/ur_rtde_check.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(ip.to_string())
        .output()
        .expect("python runs");
    let _ = sim.kill();
    let _ = sim.wait();
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "ur_rtde_check.py failed");
    assert!(
        stdout.lines().any(|l| l.ends_with(" passed, 0 failed")),
        "the script's summary line"
    );
}
