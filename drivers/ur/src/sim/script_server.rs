//! The simulator's script ports: 30001 (primary), 30002 (secondary), 30003 (real-time).
//! Clients send raw URScript. A `def name(): ... end` program replaces the running one; a few
//! bare statements (`set_standard_digital_out`, `set_tool_digital_out`, `stopj`, `stopl`) run
//! at once. On connect the primary and secondary ports send a VERSION robot message; the
//! real-time port stays silent (its clients never read it). In Local mode scripts are refused
//! (error C210 on a real controller) and logged.

use std::sync::Arc;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

use super::Shared;

/// Which script port.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Port {
    Primary,
    Secondary,
    Realtime,
}

pub(super) async fn serve(shared: Arc<Shared>, listener: TcpListener, port: Port) {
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
                    if let Err(e) = session(shared, stream, port).await {
                        tracing::debug!(%peer, ?port, error = %e, "script session ended");
                    }
                });
            }
            Err(e) => tracing::warn!(?port, error = %e, "script port accept failed"),
        }
    }
}

/// The VERSION robot message of the primary and secondary interfaces.
fn version_message(shared: &Shared) -> Vec<u8> {
    let v = shared.config.version;
    let mut body = Vec::new();
    body.push(20u8); // ROBOT_MESSAGE
    body.extend_from_slice(&0u64.to_be_bytes()); // timestamp
    body.push(0xfe); // source -2
    body.push(3); // VERSION
    let project = b"URControl";
    body.push(project.len() as u8);
    body.extend_from_slice(project);
    body.push(u8::try_from(v.major).unwrap_or(u8::MAX));
    body.push(u8::try_from(v.minor).unwrap_or(u8::MAX));
    body.extend_from_slice(&(v.bugfix as i32).to_be_bytes());
    body.extend_from_slice(&(v.build as i32).to_be_bytes());
    body.extend_from_slice(b"22-03-2021, 10:00:00");
    let mut out = ((body.len() + 4) as i32).to_be_bytes().to_vec();
    out.extend_from_slice(&body);
    out
}

async fn session(shared: Arc<Shared>, stream: TcpStream, port: Port) -> std::io::Result<()> {
    let (mut read, mut write) = stream.into_split();
    if port != Port::Realtime {
        write.write_all(&version_message(&shared)).await?;
    }
    let mut drops = shared.drop_epoch.subscribe();
    let mut shutdown = shared.shutdown.subscribe();
    let mut text = String::new();
    let mut buf = vec![0u8; 65536];
    loop {
        let n = tokio::select! {
            r = read.read(&mut buf) => r?,
            _ = drops.changed() => return Ok(()),
            _ = shutdown.changed() => return Ok(()),
        };
        if n == 0 {
            if !text.trim().is_empty() {
                run_text(&shared, &std::mem::take(&mut text));
            }
            return Ok(());
        }
        text.push_str(&String::from_utf8_lossy(buf.get(..n).unwrap_or_default()));
        while let Some(end) = complete_unit(&text) {
            let unit: String = text.drain(..end).collect();
            run_text(&shared, &unit);
        }
        if text.len() > 4 * 1024 * 1024 {
            tracing::warn!("script port: 4 MiB without a complete program, discarding");
            text.clear();
        }
    }
}

/// The byte length of the first complete unit in `text`: a whole `def`/`sec` program up to
/// its top-level `end` line, or one bare statement line.
fn complete_unit(text: &str) -> Option<usize> {
    let start = text.len() - text.trim_start().len();
    let body = text.get(start..)?;
    if body.starts_with("def ") || body.starts_with("sec ") {
        let mut offset = start;
        for line in body.split_inclusive('\n') {
            offset += line.len();
            if line.trim_end() == "end" && line.ends_with('\n') && !line.starts_with([' ', '\t']) {
                return Some(offset);
            }
        }
        None
    } else {
        body.find('\n').map(|i| start + i + 1)
    }
}

fn run_text(shared: &Shared, unit: &str) {
    let mut state = shared.state();
    if !state.remote_control {
        state.log("C210: script refused, the robot is in Local control".into());
        return;
    }
    let trimmed = unit.trim();
    if trimmed.starts_with("def ") {
        state.run_script(unit);
    } else if trimmed.starts_with("sec ") {
        tracing::info!("secondary program accepted (not interpreted)");
    } else {
        run_statement(&mut state, trimmed);
    }
}

fn call_args<'a>(line: &'a str, name: &str) -> Option<Vec<&'a str>> {
    let rest = line.strip_prefix(name)?.trim_start().strip_prefix('(')?;
    let inner = rest.trim_end().strip_suffix(')')?;
    Some(inner.split(',').map(str::trim).collect())
}

fn run_statement(state: &mut super::SimState, line: &str) {
    let boolean = |s: &str| matches!(s, "True" | "true" | "1");
    if let Some(args) = call_args(line, "set_standard_digital_out") {
        if let (Some(pin), Some(on)) = (args.first().and_then(|p| p.parse().ok()), args.get(1)) {
            state.set_digital_out(pin, boolean(on));
            return;
        }
    } else if let Some(args) = call_args(line, "set_tool_digital_out") {
        if let (Some(pin), Some(on)) = (args.first().and_then(|p| p.parse::<u8>().ok()), args.get(1))
            && pin < 2
        {
            let bit = 1u8 << pin;
            state.tool_do = if boolean(on) {
                state.tool_do | bit
            } else {
                state.tool_do & !bit
            };
            return;
        }
    } else if let Some(args) = call_args(line, "stopj").or_else(|| call_args(line, "stopl"))
        && let Some(a) = args.first().and_then(|a| a.parse::<f64>().ok())
    {
        state.stop_motion(a);
        return;
    }
    tracing::warn!(
        statement = line,
        "script statement not interpreted by pickcell-ursim"
    );
}

#[cfg(test)]
mod tests {
    use super::complete_unit;

    #[test]
    fn a_program_is_complete_at_its_top_level_end() {
        let prog = "def p():\n  if True:\n    sync()\n  end\nend\nrest";
        assert_eq!(complete_unit(prog), Some(prog.len() - 4));
        assert_eq!(complete_unit("def p():\n  sync()\n  end\n"), None);
        assert_eq!(complete_unit("stopj(2.0)\nmore"), Some(11));
    }
}
