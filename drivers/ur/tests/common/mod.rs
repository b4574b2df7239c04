//! Helpers shared by the integration tests: a simulated controller on 127.0.0.1 with free
//! ports, raw RTDE package I/O over a socket, and bounded polling.

#![allow(dead_code, unreachable_pub)]

use std::time::{Duration, Instant};

use pickcell_ur::rtde::codec::{Direction, Package, PackageReader};
use pickcell_ur::sim::{SimConfig, SimController};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// A running simulator with free ports, RUNNING, short unlock delay.
pub async fn running_sim() -> SimController {
    let mut cfg = SimConfig::default().running();
    cfg.unlock_delay = Duration::from_millis(200);
    SimController::spawn(cfg).await.expect("sim starts")
}

/// A simulator from a config.
pub async fn sim_with(cfg: SimConfig) -> SimController {
    SimController::spawn(cfg).await.expect("sim starts")
}

/// Raw RTDE over a socket, for byte-exact checks.
pub struct Raw {
    pub stream: TcpStream,
    reader: PackageReader,
}

impl Raw {
    pub async fn connect(addr: std::net::SocketAddr) -> Self {
        let stream = TcpStream::connect(addr).await.expect("connect");
        Self {
            stream,
            reader: PackageReader::new(),
        }
    }

    pub async fn send(&mut self, bytes: &[u8]) {
        self.stream.write_all(bytes).await.expect("write");
    }

    /// The next whole package as raw bytes, header included, within 2 s.
    pub async fn next_bytes(&mut self) -> Vec<u8> {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
        loop {
            if let Some(p) = self.reader.next_package().expect("framing") {
                let mut out = ((p.payload.len() + 3) as u16).to_be_bytes().to_vec();
                out.push(p.code);
                out.extend_from_slice(&p.payload);
                return out;
            }
            let mut buf = [0u8; 4096];
            let n = tokio::time::timeout_at(deadline, self.stream.read(&mut buf))
                .await
                .expect("a package within 2 s")
                .expect("read");
            assert!(n > 0, "server closed the connection");
            self.reader.push(&buf[..n]);
        }
    }

    /// The next package decoded as a controller's.
    pub async fn next(&mut self) -> Package {
        let bytes = self.next_bytes().await;
        Package::decode(Direction::ControllerToClient, bytes[2], &bytes[3..]).expect("decodes")
    }
}

/// Polls `f` every 5 ms until it is true, at most `limit`; returns whether it became true.
pub async fn eventually(limit: Duration, mut f: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < limit {
        if f() {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    f()
}

pub fn hex(s: &str) -> Vec<u8> {
    let clean: String = s.chars().filter(|c| c.is_ascii_hexdigit()).collect();
    (0..clean.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&clean[i..i + 2], 16).expect("hex"))
        .collect()
}
