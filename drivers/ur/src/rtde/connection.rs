//! One RTDE connection: the request/reply handshake (protocol version, controller version,
//! recipes, start/pause) and data packages both ways.
//!
//! Every request but `U` and `M` gets exactly one reply of the same type; while waiting for
//! it, text messages are logged and data packages skipped (as the official client does while
//! pausing). `NOT_FOUND` and `IN_USE` in a setup reply become [`UrError::FieldNotFound`] and
//! [`UrError::FieldInUse`] naming the fields.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use super::codec::{
    self, CodecError, Direction, MessageLevel, Package, PackageReader, PackageType, RecipeSlot, Value,
    ValueType,
};
use crate::error::UrError;

/// The protocol version this client negotiates.
pub const PROTOCOL_VERSION: u16 = 2;

/// The controller software version (`v` reply).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControllerVersion {
    /// 3 for CB3, 5 for e-Series, 10 for PolyScope X.
    pub major: u32,
    /// Minor.
    pub minor: u32,
    /// Bug fix.
    pub bugfix: u32,
    /// Build.
    pub build: u32,
}

impl ControllerVersion {
    /// The controller's real-time rate: 500 Hz on e-Series and later, 125 Hz on CB3.
    pub fn max_frequency_hz(&self) -> f64 {
        if self.major > 3 { 500.0 } else { 125.0 }
    }
}

impl std::fmt::Display for ControllerVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}.{}.{}", self.major, self.minor, self.bugfix, self.build)
    }
}

/// A text message from the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct TextMessage {
    /// The text.
    pub message: String,
    /// Its source.
    pub source: String,
    /// Severity.
    pub level: MessageLevel,
}

#[derive(Debug)]
struct RecipeInner {
    id: u8,
    names: Vec<String>,
    types: Vec<ValueType>,
    index: HashMap<String, usize>,
}

impl RecipeInner {
    fn new(id: u8, names: Vec<String>, types: Vec<ValueType>) -> Self {
        let index = names.iter().enumerate().map(|(i, n)| (n.clone(), i)).collect();
        Self {
            id,
            names,
            types,
            index,
        }
    }
}

/// An accepted output recipe: the id and the field types in order.
#[derive(Debug, Clone)]
pub struct OutputRecipe {
    inner: Arc<RecipeInner>,
    frequency_hz: f64,
}

impl OutputRecipe {
    /// The recipe id the controller gave.
    pub fn id(&self) -> u8 {
        self.inner.id
    }
    /// Field names, in order.
    pub fn names(&self) -> &[String] {
        &self.inner.names
    }
    /// Field types, in order.
    pub fn types(&self) -> &[ValueType] {
        &self.inner.types
    }
    /// The frequency asked for, Hz.
    pub fn frequency_hz(&self) -> f64 {
        self.frequency_hz
    }
}

/// An accepted input recipe.
#[derive(Debug, Clone)]
pub struct InputRecipe {
    inner: Arc<RecipeInner>,
}

impl InputRecipe {
    /// The recipe id the controller gave.
    pub fn id(&self) -> u8 {
        self.inner.id
    }
    /// Field names, in order.
    pub fn names(&self) -> &[String] {
        &self.inner.names
    }
    /// Field types, in order.
    pub fn types(&self) -> &[ValueType] {
        &self.inner.types
    }

    /// Encodes a `U` package of this recipe, checking the values against its types.
    pub fn encode(&self, values: &[Value]) -> Result<Vec<u8>, UrError> {
        let bytes = codec::encode_values(&self.inner.types, values).map_err(|e| UrError::BadValue {
            what: format!("input recipe {} ({})", self.inner.id, self.inner.names.join(",")),
            reason: e.to_string(),
        })?;
        Package::Data {
            recipe_id: self.inner.id,
            values: bytes,
        }
        .encode()
        .map_err(|e| UrError::BadValue {
            what: format!("input recipe {}", self.inner.id),
            reason: e.to_string(),
        })
    }
}

/// One decoded output data package.
#[derive(Debug, Clone)]
pub struct OutputData {
    recipe: Arc<RecipeInner>,
    values: Vec<Value>,
    /// When this process received it.
    pub received_at: Instant,
}

impl OutputData {
    /// The value of a field of the recipe.
    pub fn get(&self, name: &str) -> Option<&Value> {
        self.recipe.index.get(name).and_then(|&i| self.values.get(i))
    }
    /// A scalar numeric field as a double.
    pub fn f64(&self, name: &str) -> Option<f64> {
        self.get(name).and_then(Value::as_f64)
    }
    /// An integer field.
    pub fn i64(&self, name: &str) -> Option<i64> {
        self.get(name).and_then(Value::as_i64)
    }
    /// A `VECTOR6D` field.
    pub fn vector6d(&self, name: &str) -> Option<[f64; 6]> {
        self.get(name).and_then(Value::as_vector6d)
    }
    /// All values, in recipe order.
    pub fn values(&self) -> &[Value] {
        &self.values
    }
    /// The controller's `timestamp`, if the recipe has it.
    pub fn timestamp(&self) -> Option<f64> {
        self.f64("timestamp")
    }
}

/// What [`RtdeConnection::recv`] returns.
#[derive(Debug, Clone)]
pub enum Incoming {
    /// An output data package.
    Data(OutputData),
    /// A text message.
    Text(TextMessage),
}

/// One RTDE connection, owned by one task.
#[derive(Debug)]
pub struct RtdeConnection {
    stream: TcpStream,
    reader: PackageReader,
    peer: String,
    reply_timeout: Duration,
    output: Option<OutputRecipe>,
    read_buf: Vec<u8>,
}

impl RtdeConnection {
    /// Opens a TCP connection (no handshake yet). `reply_timeout` bounds each handshake reply.
    pub async fn connect(
        addr: &str,
        connect_timeout: Duration,
        reply_timeout: Duration,
    ) -> Result<Self, UrError> {
        let peer = addr.to_string();
        let stream = match tokio::time::timeout(connect_timeout, TcpStream::connect(addr)).await {
            Ok(Ok(s)) => s,
            Ok(Err(source)) => return Err(UrError::Connect { peer, source }),
            Err(_) => {
                return Err(UrError::Timeout {
                    peer,
                    waiting_for: "TCP connect".into(),
                    after: connect_timeout,
                });
            }
        };
        // Small packages at 500 Hz: do not let Nagle hold our input packages back.
        stream.set_nodelay(true).map_err(|source| UrError::Io {
            peer: peer.clone(),
            source,
        })?;
        Ok(Self {
            stream,
            reader: PackageReader::new(),
            peer,
            reply_timeout,
            output: None,
            read_buf: vec![0; 8192],
        })
    }

    /// The address this connection goes to.
    pub fn peer(&self) -> &str {
        &self.peer
    }

    /// The output recipe set up on this connection, if any.
    pub fn output_recipe(&self) -> Option<&OutputRecipe> {
        self.output.as_ref()
    }

    /// Writes raw bytes (an encoded package).
    pub async fn write_raw(&mut self, bytes: &[u8]) -> Result<(), UrError> {
        self.stream.write_all(bytes).await.map_err(|source| UrError::Io {
            peer: self.peer.clone(),
            source,
        })
    }

    async fn send(&mut self, package: &Package) -> Result<(), UrError> {
        let bytes = package.encode().map_err(|source| UrError::Codec {
            peer: self.peer.clone(),
            source,
        })?;
        self.write_raw(&bytes).await
    }

    /// Reads the next package from the stream (no timeout).
    async fn read_package(&mut self) -> Result<Package, UrError> {
        loop {
            match self.reader.next_package() {
                Ok(Some(raw)) => {
                    return Package::decode(Direction::ControllerToClient, raw.code, &raw.payload).map_err(
                        |source| UrError::Codec {
                            peer: self.peer.clone(),
                            source,
                        },
                    );
                }
                Ok(None) => {}
                Err(source) => {
                    return Err(UrError::Codec {
                        peer: self.peer.clone(),
                        source,
                    });
                }
            }
            let n = self
                .stream
                .read(&mut self.read_buf)
                .await
                .map_err(|source| UrError::Io {
                    peer: self.peer.clone(),
                    source,
                })?;
            if n == 0 {
                return Err(UrError::Closed {
                    peer: self.peer.clone(),
                });
            }
            let chunk = self.read_buf.get(..n).unwrap_or_default();
            self.reader.push(chunk);
        }
    }

    /// Sends a request and waits for the reply of the same type, logging text messages and
    /// skipping data packages meanwhile.
    async fn request(&mut self, package: Package, what: &str) -> Result<Package, UrError> {
        let want = package.package_type();
        self.send(&package).await?;
        let deadline = tokio::time::Instant::now() + self.reply_timeout;
        loop {
            let reply = match tokio::time::timeout_at(deadline, self.read_package()).await {
                Ok(r) => r?,
                Err(_) => {
                    return Err(UrError::Timeout {
                        peer: self.peer.clone(),
                        waiting_for: format!("reply to {what}"),
                        after: self.reply_timeout,
                    });
                }
            };
            match reply {
                Package::TextMessage {
                    message,
                    source,
                    level,
                } => {
                    tracing::info!(peer = %self.peer, ?level, %source, %message, "RTDE text message");
                }
                Package::Data { .. } if want != PackageType::DataPackage => {}
                other if other.package_type() == want => return Ok(other),
                other => {
                    return Err(UrError::Protocol {
                        peer: self.peer.clone(),
                        what: format!(
                            "expected a '{}' reply to {what}, got a '{}' package",
                            char::from(want.code()),
                            char::from(other.package_type().code())
                        ),
                    });
                }
            }
        }
    }

    /// `V`: asks for protocol version 2; an error when refused.
    pub async fn negotiate_protocol_version(&mut self) -> Result<(), UrError> {
        match self
            .request(
                Package::RequestProtocolVersion {
                    version: PROTOCOL_VERSION,
                },
                "protocol version request",
            )
            .await?
        {
            Package::ProtocolVersionReply { accepted: true } => Ok(()),
            _ => Err(UrError::VersionRefused {
                peer: self.peer.clone(),
                version: PROTOCOL_VERSION,
            }),
        }
    }

    /// `v`: the controller software version.
    pub async fn controller_version(&mut self) -> Result<ControllerVersion, UrError> {
        match self
            .request(Package::GetUrcontrolVersion, "controller version request")
            .await?
        {
            Package::UrcontrolVersion {
                major,
                minor,
                bugfix,
                build,
            } => Ok(ControllerVersion {
                major,
                minor,
                bugfix,
                build,
            }),
            other => Err(self.unexpected(&other, "controller version request")),
        }
    }

    fn unexpected(&self, got: &Package, what: &str) -> UrError {
        UrError::Protocol {
            peer: self.peer.clone(),
            what: format!("unexpected reply to {what}: {got:?}"),
        }
    }

    fn check_slots(
        &self,
        names: &[String],
        slots: &[RecipeSlot],
        what: &str,
    ) -> Result<Vec<ValueType>, UrError> {
        if slots.len() != names.len() {
            return Err(UrError::Protocol {
                peer: self.peer.clone(),
                what: format!("{what}: {} types for {} names", slots.len(), names.len()),
            });
        }
        let pick = |want: RecipeSlot| -> Vec<String> {
            names
                .iter()
                .zip(slots)
                .filter(|(_, s)| **s == want)
                .map(|(n, _)| n.clone())
                .collect()
        };
        let not_found = pick(RecipeSlot::NotFound);
        if !not_found.is_empty() {
            return Err(UrError::FieldNotFound {
                peer: self.peer.clone(),
                names: not_found,
            });
        }
        let in_use = pick(RecipeSlot::InUse);
        if !in_use.is_empty() {
            return Err(UrError::FieldInUse {
                peer: self.peer.clone(),
                names: in_use,
            });
        }
        Ok(slots
            .iter()
            .filter_map(|s| match s {
                RecipeSlot::Type(t) => Some(*t),
                _ => None,
            })
            .collect())
    }

    /// `O`: sets up the output recipe at `frequency_hz`.
    pub async fn setup_outputs(
        &mut self,
        frequency_hz: f64,
        names: &[String],
    ) -> Result<OutputRecipe, UrError> {
        let reply = self
            .request(
                Package::SetupOutputs {
                    frequency_hz,
                    names: names.to_vec(),
                },
                "output setup",
            )
            .await?;
        let Package::SetupOutputsReply { recipe_id, types } = reply else {
            return Err(self.unexpected(&reply, "output setup"));
        };
        let types = self.check_slots(names, &types, "output setup")?;
        if recipe_id == 0 {
            return Err(UrError::Refused {
                peer: self.peer.clone(),
                what: "the output recipe (id 0)".into(),
            });
        }
        let recipe = OutputRecipe {
            inner: Arc::new(RecipeInner::new(recipe_id, names.to_vec(), types)),
            frequency_hz,
        };
        self.output = Some(recipe.clone());
        Ok(recipe)
    }

    /// `I`: sets up an input recipe.
    pub async fn setup_inputs(&mut self, names: &[String]) -> Result<InputRecipe, UrError> {
        let reply = self
            .request(
                Package::SetupInputs {
                    names: names.to_vec(),
                },
                "input setup",
            )
            .await?;
        let Package::SetupInputsReply { recipe_id, types } = reply else {
            return Err(self.unexpected(&reply, "input setup"));
        };
        let types = self.check_slots(names, &types, "input setup")?;
        if recipe_id == 0 {
            return Err(UrError::Refused {
                peer: self.peer.clone(),
                what: format!("the input recipe {} (id 0)", names.join(",")),
            });
        }
        Ok(InputRecipe {
            inner: Arc::new(RecipeInner::new(recipe_id, names.to_vec(), types)),
        })
    }

    /// `S`: starts the output stream.
    pub async fn start(&mut self) -> Result<(), UrError> {
        match self.request(Package::Start, "start").await? {
            Package::StartReply { accepted: true } => Ok(()),
            _ => Err(UrError::Refused {
                peer: self.peer.clone(),
                what: "to start synchronisation".into(),
            }),
        }
    }

    /// `P`: pauses the output stream (data packages still queued are skipped).
    pub async fn pause(&mut self) -> Result<(), UrError> {
        match self.request(Package::Pause, "pause").await? {
            Package::PauseReply { accepted: true } => Ok(()),
            _ => Err(UrError::Refused {
                peer: self.peer.clone(),
                what: "to pause synchronisation".into(),
            }),
        }
    }

    /// Sends an input data package.
    pub async fn send_inputs(&mut self, recipe: &InputRecipe, values: &[Value]) -> Result<(), UrError> {
        let bytes = recipe.encode(values)?;
        self.write_raw(&bytes).await
    }

    /// The next data package or text message. Other package types are protocol errors.
    pub async fn recv(&mut self) -> Result<Incoming, UrError> {
        match self.read_package().await? {
            Package::TextMessage {
                message,
                source,
                level,
            } => Ok(Incoming::Text(TextMessage {
                message,
                source,
                level,
            })),
            Package::Data { recipe_id, values } => {
                let received_at = Instant::now();
                let Some(recipe) = self.output.as_ref() else {
                    return Err(UrError::Protocol {
                        peer: self.peer.clone(),
                        what: format!("data package for recipe {recipe_id} before any output setup"),
                    });
                };
                if recipe_id != recipe.id() {
                    return Err(UrError::Protocol {
                        peer: self.peer.clone(),
                        what: format!("data package for recipe {recipe_id}, ours is {}", recipe.id()),
                    });
                }
                let values =
                    codec::decode_values(recipe.types(), &values).map_err(|source: CodecError| {
                        UrError::Codec {
                            peer: self.peer.clone(),
                            source,
                        }
                    })?;
                Ok(Incoming::Data(OutputData {
                    recipe: recipe.inner.clone(),
                    values,
                    received_at,
                }))
            }
            other => Err(UrError::Protocol {
                peer: self.peer.clone(),
                what: format!(
                    "unsolicited '{}' package",
                    char::from(other.package_type().code())
                ),
            }),
        }
    }

    /// The next data package, logging text messages; at most `limit` of waiting.
    pub async fn recv_data(&mut self, limit: Duration) -> Result<OutputData, UrError> {
        let deadline = tokio::time::Instant::now() + limit;
        loop {
            match tokio::time::timeout_at(deadline, self.recv()).await {
                Ok(Ok(Incoming::Data(d))) => return Ok(d),
                Ok(Ok(Incoming::Text(t))) => {
                    tracing::info!(peer = %self.peer, level = ?t.level, source = %t.source, message = %t.message, "RTDE text message");
                }
                Ok(Err(e)) => return Err(e),
                Err(_) => {
                    return Err(UrError::Stale {
                        peer: self.peer.clone(),
                        after: limit,
                    });
                }
            }
        }
    }

    /// Sends a text message to the controller (it logs it).
    pub async fn send_text(
        &mut self,
        message: &str,
        source: &str,
        level: MessageLevel,
    ) -> Result<(), UrError> {
        self.send(&Package::TextMessage {
            message: message.into(),
            source: source.into(),
            level,
        })
        .await
    }
}
