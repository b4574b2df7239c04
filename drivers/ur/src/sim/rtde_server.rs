//! The simulator's RTDE server: the handshake as ur-protocols.md describes it (protocol 2,
//! controller version, output recipe at up to the controller rate, input recipes numbered per
//! connection from 1, `NOT_FOUND` / `IN_USE`, start, pause in any state), output packages
//! every N ticks, input packages applied whether or not the stream has started.

use std::sync::Arc;
use std::time::Instant;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::OwnedWriteHalf;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::broadcast;

use super::{Shared, SimState};
use crate::rtde::codec::{self, Direction, Package, PackageReader, RecipeSlot, ValueType};
use crate::rtde::fields;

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
                    let id = shared.conn_id();
                    tracing::debug!(%peer, id, "RTDE client connected");
                    let mut session = Session::new(shared.clone(), id);
                    let outcome = session.run(stream).await;
                    session.release();
                    tracing::debug!(%peer, id, ?outcome, "RTDE client gone");
                });
            }
            Err(e) => tracing::warn!(error = %e, "RTDE accept failed"),
        }
    }
}

struct Output {
    names: Vec<String>,
    types: Vec<ValueType>,
    id: u8,
    every_ticks: u64,
}

struct Input {
    names: Vec<String>,
    types: Vec<ValueType>,
}

struct Session {
    shared: Arc<Shared>,
    id: u64,
    output: Option<Output>,
    output_count: u8,
    inputs: Vec<Input>,
    started: bool,
}

impl Session {
    fn new(shared: Arc<Shared>, id: u64) -> Self {
        Self {
            shared,
            id,
            output: None,
            output_count: 0,
            inputs: Vec::new(),
            started: false,
        }
    }

    fn release(&self) {
        let mut sw = self.shared.switches();
        sw.owners.retain(|_, owner| *owner != self.id);
    }

    async fn run(&mut self, stream: TcpStream) -> Result<(), String> {
        let _ = stream.set_nodelay(true);
        let (mut read, mut write) = stream.into_split();
        let mut reader = PackageReader::new();
        let mut buf = vec![0u8; 16384];
        let mut ticks = self.shared.ticks.subscribe();
        let mut drops = self.shared.drop_epoch.subscribe();
        let mut shutdown = self.shared.shutdown.subscribe();
        loop {
            enum Ev {
                Read(std::io::Result<usize>),
                Tick(Result<Arc<SimState>, broadcast::error::RecvError>),
                Drop,
            }
            let ev = tokio::select! {
                r = read.read(&mut buf) => Ev::Read(r),
                t = ticks.recv() => Ev::Tick(t),
                _ = drops.changed() => Ev::Drop,
                _ = shutdown.changed() => Ev::Drop,
            };
            match ev {
                Ev::Drop => return Err("dropped by the controller".into()),
                Ev::Read(Ok(0)) => return Ok(()),
                Ev::Read(Err(e)) => return Err(e.to_string()),
                Ev::Read(Ok(n)) => {
                    reader.push(buf.get(..n).unwrap_or_default());
                    loop {
                        match reader.next_package() {
                            Ok(Some(raw)) => self.handle(raw.code, &raw.payload, &mut write).await?,
                            Ok(None) => break,
                            Err(e) => return Err(format!("unframeable input, closing: {e}")),
                        }
                    }
                }
                Ev::Tick(Ok(state)) => self.stream(&state, &mut write).await?,
                Ev::Tick(Err(broadcast::error::RecvError::Lagged(n))) => {
                    tracing::warn!(
                        id = self.id,
                        missed = n,
                        "RTDE session fell behind the controller tick"
                    );
                }
                Ev::Tick(Err(broadcast::error::RecvError::Closed)) => return Ok(()),
            }
        }
    }

    async fn stream(&mut self, state: &SimState, write: &mut OwnedWriteHalf) -> Result<(), String> {
        let Some(out) = self.output.as_ref().filter(|_| self.started) else {
            return Ok(());
        };
        if !state.tick.is_multiple_of(out.every_ticks) {
            return Ok(());
        }
        if self
            .shared
            .switches()
            .stall_until
            .is_some_and(|t| Instant::now() < t)
        {
            return Ok(());
        }
        let values: Vec<_> = out
            .names
            .iter()
            .zip(&out.types)
            .map(|(n, t)| state.output_value(n, *t))
            .collect();
        let bytes = codec::encode_values(&out.types, &values).map_err(|e| e.to_string())?;
        let package = Package::Data {
            recipe_id: out.id,
            values: bytes,
        }
        .encode()
        .map_err(|e| e.to_string())?;
        write.write_all(&package).await.map_err(|e| e.to_string())
    }

    async fn reply(&self, write: &mut OwnedWriteHalf, package: Package) -> Result<(), String> {
        let bytes = package.encode().map_err(|e| e.to_string())?;
        write.write_all(&bytes).await.map_err(|e| e.to_string())
    }

    async fn handle(&mut self, code: u8, payload: &[u8], write: &mut OwnedWriteHalf) -> Result<(), String> {
        let package = match Package::decode(Direction::ClientToController, code, payload) {
            Ok(p) => p,
            Err(e) => {
                tracing::warn!(id = self.id, error = %e, "RTDE: ignoring a bad package");
                return Ok(());
            }
        };
        match package {
            Package::RequestProtocolVersion { version } => {
                self.reply(
                    write,
                    Package::ProtocolVersionReply {
                        accepted: version == 2,
                    },
                )
                .await
            }
            Package::GetUrcontrolVersion => {
                let v = self.shared.config.version;
                self.reply(
                    write,
                    Package::UrcontrolVersion {
                        major: v.major,
                        minor: v.minor,
                        bugfix: v.bugfix,
                        build: v.build,
                    },
                )
                .await
            }
            Package::SetupOutputs { frequency_hz, names } => {
                let rate = self.shared.config.rate_hz();
                let slots: Vec<RecipeSlot> = names
                    .iter()
                    .map(|n| match fields::lookup(n) {
                        Some(f) if f.direction.readable() => RecipeSlot::Type(f.value_type),
                        _ => RecipeSlot::NotFound,
                    })
                    .collect();
                let types: Vec<ValueType> = slots
                    .iter()
                    .filter_map(|s| match s {
                        RecipeSlot::Type(t) => Some(*t),
                        _ => None,
                    })
                    .collect();
                let ok = types.len() == names.len();
                let freq = if frequency_hz.is_finite() && frequency_hz > 0.0 {
                    frequency_hz.min(rate)
                } else {
                    rate
                };
                let every_ticks = ((rate / freq).round() as u64).max(1);
                let id = if ok {
                    self.output_count = self.output_count.saturating_add(1);
                    self.output = Some(Output {
                        names,
                        types,
                        id: self.output_count,
                        every_ticks,
                    });
                    self.output_count
                } else {
                    0
                };
                self.reply(
                    write,
                    Package::SetupOutputsReply {
                        recipe_id: id,
                        types: slots,
                    },
                )
                .await
            }
            Package::SetupInputs { names } => {
                let slots: Vec<RecipeSlot> = {
                    let sw = self.shared.switches();
                    names
                        .iter()
                        .map(|n| match fields::lookup(n) {
                            Some(f) if f.direction.writable() => {
                                let taken =
                                    sw.in_use.contains(n) || sw.owners.get(n).is_some_and(|o| *o != self.id);
                                if taken {
                                    RecipeSlot::InUse
                                } else {
                                    RecipeSlot::Type(f.value_type)
                                }
                            }
                            _ => RecipeSlot::NotFound,
                        })
                        .collect()
                };
                let ok = slots.iter().all(|s| matches!(s, RecipeSlot::Type(_)));
                let id = if ok && self.inputs.len() < 255 {
                    let types = slots
                        .iter()
                        .filter_map(|s| match s {
                            RecipeSlot::Type(t) => Some(*t),
                            _ => None,
                        })
                        .collect();
                    let mut sw = self.shared.switches();
                    for n in &names {
                        sw.owners.insert(n.clone(), self.id);
                    }
                    drop(sw);
                    self.inputs.push(Input { names, types });
                    u8::try_from(self.inputs.len()).unwrap_or(0)
                } else {
                    0
                };
                self.reply(
                    write,
                    Package::SetupInputsReply {
                        recipe_id: id,
                        types: slots,
                    },
                )
                .await
            }
            Package::Start => {
                self.started = self.output.is_some() || !self.inputs.is_empty();
                self.reply(
                    write,
                    Package::StartReply {
                        accepted: self.started,
                    },
                )
                .await
            }
            Package::Pause => {
                self.started = false;
                self.reply(write, Package::PauseReply { accepted: true }).await
            }
            Package::Data { recipe_id, values } => {
                let Some(input) = usize::from(recipe_id)
                    .checked_sub(1)
                    .and_then(|i| self.inputs.get(i))
                else {
                    tracing::warn!(
                        id = self.id,
                        recipe_id,
                        "RTDE: data package for an unknown input recipe"
                    );
                    return Ok(());
                };
                match codec::decode_values(&input.types, &values) {
                    Ok(decoded) => self.shared.state().apply_inputs(&input.names, &decoded),
                    Err(e) => {
                        tracing::warn!(id = self.id, recipe_id, error = %e, "RTDE: bad input data package")
                    }
                }
                Ok(())
            }
            Package::TextMessage {
                message,
                source,
                level,
            } => {
                tracing::info!(id = self.id, ?level, %source, %message, "RTDE text message from a client");
                Ok(())
            }
            other => {
                tracing::warn!(id = self.id, package = ?other, "RTDE: a reply-type package from a client");
                Ok(())
            }
        }
    }
}
