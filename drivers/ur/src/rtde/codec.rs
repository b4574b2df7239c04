//! RTDE wire format: framing, package types and value types (protocol version 2, with the
//! version-1 forms of the output setup named where they differ).
//!
//! Every package is `uint16 package_size` (counting the three header bytes), `uint8 type`,
//! then the payload; all numbers big-endian. [`PackageReader`] cuts packages out of a byte
//! stream in any segmentation; [`Package::decode`] and [`Package::encode`] turn payloads into
//! typed packages and back. Nothing here panics on any input: every malformed byte sequence
//! is a [`CodecError`] that names the package and what was wrong.

use std::fmt;

/// Size of the package header: `uint16 size` + `uint8 type`.
pub const HEADER_LEN: usize = 3;
/// Largest package the 16-bit size field can describe.
pub const MAX_PACKAGE_LEN: usize = u16::MAX as usize;

/// Errors decoding or encoding RTDE packages.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CodecError {
    /// The header's size is smaller than the header itself: the stream cannot be resynchronised.
    #[error("RTDE package header says size {size}, less than the 3-byte header")]
    BadSize {
        /// The size field.
        size: u16,
    },
    /// A package type byte this protocol does not know.
    #[error("unknown RTDE package type {code:#04x}")]
    UnknownType {
        /// The type byte.
        code: u8,
    },
    /// The payload is shorter or longer than the package type requires.
    #[error("RTDE package '{kind}': payload of {got} bytes, expected {expected}")]
    BadLength {
        /// Which package.
        kind: char,
        /// Payload bytes present.
        got: usize,
        /// What was expected (a number or a description).
        expected: String,
    },
    /// A string in the payload is not UTF-8 / ASCII.
    #[error("RTDE package '{kind}': {what} is not valid UTF-8")]
    BadText {
        /// Which package.
        kind: char,
        /// Which string.
        what: &'static str,
    },
    /// A `types` string names a type that is not an RTDE value type.
    #[error("unknown RTDE value type '{name}'")]
    UnknownValueType {
        /// The name as received.
        name: String,
    },
    /// A value does not have the type its recipe slot requires.
    #[error("value {index} is a {got:?}, the recipe wants {expected:?}")]
    WrongValueType {
        /// Position in the recipe.
        index: usize,
        /// The value's type.
        got: ValueType,
        /// The recipe's type.
        expected: ValueType,
    },
    /// An encoded package would not fit the 16-bit size field.
    #[error("RTDE package '{kind}' of {len} bytes does not fit the 16-bit size field")]
    TooLong {
        /// Which package.
        kind: char,
        /// The length it would have.
        len: usize,
    },
}

/// Which side sent a package: the payload layouts of requests and replies differ.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// A client's request or input data.
    ClientToController,
    /// A controller's reply, output data or text message.
    ControllerToClient,
}

/// The RTDE package type codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum PackageType {
    /// `V` REQUEST_PROTOCOL_VERSION.
    RequestProtocolVersion,
    /// `v` GET_URCONTROL_VERSION.
    GetUrcontrolVersion,
    /// `M` TEXT_MESSAGE.
    TextMessage,
    /// `U` DATA_PACKAGE.
    DataPackage,
    /// `O` CONTROL_PACKAGE_SETUP_OUTPUTS.
    SetupOutputs,
    /// `I` CONTROL_PACKAGE_SETUP_INPUTS.
    SetupInputs,
    /// `S` CONTROL_PACKAGE_START.
    Start,
    /// `P` CONTROL_PACKAGE_PAUSE.
    Pause,
}

impl PackageType {
    /// The type for a header byte.
    pub fn from_code(code: u8) -> Result<Self, CodecError> {
        Ok(match code {
            b'V' => Self::RequestProtocolVersion,
            b'v' => Self::GetUrcontrolVersion,
            b'M' => Self::TextMessage,
            b'U' => Self::DataPackage,
            b'O' => Self::SetupOutputs,
            b'I' => Self::SetupInputs,
            b'S' => Self::Start,
            b'P' => Self::Pause,
            _ => return Err(CodecError::UnknownType { code }),
        })
    }

    /// The header byte (an ASCII letter).
    pub fn code(self) -> u8 {
        match self {
            Self::RequestProtocolVersion => b'V',
            Self::GetUrcontrolVersion => b'v',
            Self::TextMessage => b'M',
            Self::DataPackage => b'U',
            Self::SetupOutputs => b'O',
            Self::SetupInputs => b'I',
            Self::Start => b'S',
            Self::Pause => b'P',
        }
    }
}

/// The value types of RTDE data packages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ValueType {
    /// `BOOL`: one byte, 0 or 1.
    Bool,
    /// `UINT8`.
    Uint8,
    /// `UINT32`.
    Uint32,
    /// `UINT64`.
    Uint64,
    /// `INT32`.
    Int32,
    /// `DOUBLE`: IEEE-754, 8 bytes.
    Double,
    /// `VECTOR3D`: three doubles.
    Vector3d,
    /// `VECTOR6D`: six doubles.
    Vector6d,
    /// `VECTOR6INT32`: six int32.
    Vector6Int32,
    /// `VECTOR6UINT32`: six uint32.
    Vector6Uint32,
}

impl ValueType {
    /// The name in a `types` string.
    pub fn name(self) -> &'static str {
        match self {
            Self::Bool => "BOOL",
            Self::Uint8 => "UINT8",
            Self::Uint32 => "UINT32",
            Self::Uint64 => "UINT64",
            Self::Int32 => "INT32",
            Self::Double => "DOUBLE",
            Self::Vector3d => "VECTOR3D",
            Self::Vector6d => "VECTOR6D",
            Self::Vector6Int32 => "VECTOR6INT32",
            Self::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// The type for a name in a `types` string, `None` if it is not a value type
    /// (`NOT_FOUND` and `IN_USE` are not: see [`RecipeSlot`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "BOOL" => Self::Bool,
            "UINT8" => Self::Uint8,
            "UINT32" => Self::Uint32,
            "UINT64" => Self::Uint64,
            "INT32" => Self::Int32,
            "DOUBLE" => Self::Double,
            "VECTOR3D" => Self::Vector3d,
            "VECTOR6D" => Self::Vector6d,
            "VECTOR6INT32" => Self::Vector6Int32,
            "VECTOR6UINT32" => Self::Vector6Uint32,
            _ => return None,
        })
    }

    /// Bytes on the wire.
    pub fn wire_len(self) -> usize {
        match self {
            Self::Bool | Self::Uint8 => 1,
            Self::Uint32 | Self::Int32 => 4,
            Self::Uint64 | Self::Double => 8,
            Self::Vector3d => 24,
            Self::Vector6d => 48,
            Self::Vector6Int32 | Self::Vector6Uint32 => 24,
        }
    }

    /// The zero value of this type.
    pub fn zero(self) -> Value {
        match self {
            Self::Bool => Value::Bool(false),
            Self::Uint8 => Value::Uint8(0),
            Self::Uint32 => Value::Uint32(0),
            Self::Uint64 => Value::Uint64(0),
            Self::Int32 => Value::Int32(0),
            Self::Double => Value::Double(0.0),
            Self::Vector3d => Value::Vector3d([0.0; 3]),
            Self::Vector6d => Value::Vector6d([0.0; 6]),
            Self::Vector6Int32 => Value::Vector6Int32([0; 6]),
            Self::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }
}

impl fmt::Display for ValueType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One entry of a setup reply's `types` string.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecipeSlot {
    /// The field exists and has this type.
    Type(ValueType),
    /// `NOT_FOUND`: the controller does not know the name.
    NotFound,
    /// `IN_USE`: another client or a fieldbus owns this input.
    InUse,
}

impl RecipeSlot {
    /// Parses one entry of a `types` string.
    pub fn parse(name: &str) -> Result<Self, CodecError> {
        match name {
            "NOT_FOUND" => Ok(Self::NotFound),
            "IN_USE" => Ok(Self::InUse),
            other => {
                ValueType::from_name(other)
                    .map(Self::Type)
                    .ok_or_else(|| CodecError::UnknownValueType {
                        name: other.to_string(),
                    })
            }
        }
    }

    /// The entry as written in a `types` string.
    pub fn name(self) -> &'static str {
        match self {
            Self::Type(t) => t.name(),
            Self::NotFound => "NOT_FOUND",
            Self::InUse => "IN_USE",
        }
    }
}

/// A value in a data package.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// `BOOL`.
    Bool(bool),
    /// `UINT8`.
    Uint8(u8),
    /// `UINT32`.
    Uint32(u32),
    /// `UINT64`.
    Uint64(u64),
    /// `INT32`.
    Int32(i32),
    /// `DOUBLE`.
    Double(f64),
    /// `VECTOR3D`.
    Vector3d([f64; 3]),
    /// `VECTOR6D`.
    Vector6d([f64; 6]),
    /// `VECTOR6INT32`.
    Vector6Int32([i32; 6]),
    /// `VECTOR6UINT32`.
    Vector6Uint32([u32; 6]),
}

impl Value {
    /// This value's type.
    pub fn value_type(&self) -> ValueType {
        match self {
            Self::Bool(_) => ValueType::Bool,
            Self::Uint8(_) => ValueType::Uint8,
            Self::Uint32(_) => ValueType::Uint32,
            Self::Uint64(_) => ValueType::Uint64,
            Self::Int32(_) => ValueType::Int32,
            Self::Double(_) => ValueType::Double,
            Self::Vector3d(_) => ValueType::Vector3d,
            Self::Vector6d(_) => ValueType::Vector6d,
            Self::Vector6Int32(_) => ValueType::Vector6Int32,
            Self::Vector6Uint32(_) => ValueType::Vector6Uint32,
        }
    }

    /// The value as a double, for the scalar numeric types.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Self::Double(v) => Some(v),
            Self::Int32(v) => Some(f64::from(v)),
            Self::Uint32(v) => Some(f64::from(v)),
            Self::Uint8(v) => Some(f64::from(v)),
            Self::Uint64(v) => Some(v as f64),
            Self::Bool(v) => Some(if v { 1.0 } else { 0.0 }),
            _ => None,
        }
    }

    /// The value as an i64, for the integer and boolean types.
    pub fn as_i64(&self) -> Option<i64> {
        match *self {
            Self::Int32(v) => Some(i64::from(v)),
            Self::Uint32(v) => Some(i64::from(v)),
            Self::Uint8(v) => Some(i64::from(v)),
            Self::Uint64(v) => i64::try_from(v).ok(),
            Self::Bool(v) => Some(i64::from(v)),
            _ => None,
        }
    }

    /// The value as six doubles, for `VECTOR6D`.
    pub fn as_vector6d(&self) -> Option<[f64; 6]> {
        match *self {
            Self::Vector6d(v) => Some(v),
            _ => None,
        }
    }

    fn encode_into(&self, out: &mut Vec<u8>) {
        match *self {
            Self::Bool(v) => out.push(u8::from(v)),
            Self::Uint8(v) => out.push(v),
            Self::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Vector3d(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Self::Vector6d(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Self::Vector6Int32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Self::Vector6Uint32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
        }
    }
}

/// A bounds-checked big-endian reader over a payload.
struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, pos: 0 }
    }

    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.pos.checked_add(n)?;
        let slice = self.bytes.get(self.pos..end)?;
        self.pos = end;
        Some(slice)
    }

    fn array<const N: usize>(&mut self) -> Option<[u8; N]> {
        self.take(N).and_then(|s| s.try_into().ok())
    }

    fn u8(&mut self) -> Option<u8> {
        self.array::<1>().map(|b| b[0])
    }

    fn u16(&mut self) -> Option<u16> {
        self.array().map(u16::from_be_bytes)
    }

    fn u32(&mut self) -> Option<u32> {
        self.array().map(u32::from_be_bytes)
    }

    fn i32(&mut self) -> Option<i32> {
        self.array().map(i32::from_be_bytes)
    }

    fn u64(&mut self) -> Option<u64> {
        self.array().map(u64::from_be_bytes)
    }

    fn f64(&mut self) -> Option<f64> {
        self.array().map(f64::from_be_bytes)
    }

    fn rest(&mut self) -> &'a [u8] {
        let rest = self.bytes.get(self.pos..).unwrap_or_default();
        self.pos = self.bytes.len();
        rest
    }

    fn remaining(&self) -> usize {
        self.bytes.len().saturating_sub(self.pos)
    }
}

fn read_value(cur: &mut Cursor<'_>, t: ValueType) -> Option<Value> {
    Some(match t {
        ValueType::Bool => Value::Bool(cur.u8()? != 0),
        ValueType::Uint8 => Value::Uint8(cur.u8()?),
        ValueType::Uint32 => Value::Uint32(cur.u32()?),
        ValueType::Uint64 => Value::Uint64(cur.u64()?),
        ValueType::Int32 => Value::Int32(cur.i32()?),
        ValueType::Double => Value::Double(cur.f64()?),
        ValueType::Vector3d => Value::Vector3d([cur.f64()?, cur.f64()?, cur.f64()?]),
        ValueType::Vector6d => Value::Vector6d([
            cur.f64()?,
            cur.f64()?,
            cur.f64()?,
            cur.f64()?,
            cur.f64()?,
            cur.f64()?,
        ]),
        ValueType::Vector6Int32 => Value::Vector6Int32([
            cur.i32()?,
            cur.i32()?,
            cur.i32()?,
            cur.i32()?,
            cur.i32()?,
            cur.i32()?,
        ]),
        ValueType::Vector6Uint32 => Value::Vector6Uint32([
            cur.u32()?,
            cur.u32()?,
            cur.u32()?,
            cur.u32()?,
            cur.u32()?,
            cur.u32()?,
        ]),
    })
}

/// Bytes that the values of `types` take in a data package (without the recipe id).
pub fn values_len(types: &[ValueType]) -> usize {
    types.iter().map(|t| t.wire_len()).sum()
}

/// Decodes the values of a data package (after the recipe id) by the recipe's types.
/// The byte count must match exactly.
pub fn decode_values(types: &[ValueType], bytes: &[u8]) -> Result<Vec<Value>, CodecError> {
    let expected = values_len(types);
    if bytes.len() != expected {
        return Err(CodecError::BadLength {
            kind: 'U',
            got: bytes.len() + 1,
            expected: format!("{} (recipe id + {} values)", expected + 1, types.len()),
        });
    }
    let mut cur = Cursor::new(bytes);
    types
        .iter()
        .map(|&t| {
            read_value(&mut cur, t).ok_or_else(|| CodecError::BadLength {
                kind: 'U',
                got: bytes.len() + 1,
                expected: format!("{}", expected + 1),
            })
        })
        .collect()
}

/// Encodes values in recipe order, checking each against the recipe's type.
pub fn encode_values(types: &[ValueType], values: &[Value]) -> Result<Vec<u8>, CodecError> {
    if types.len() != values.len() {
        return Err(CodecError::BadLength {
            kind: 'U',
            got: values.len(),
            expected: format!("{} values", types.len()),
        });
    }
    let mut out = Vec::with_capacity(values_len(types));
    for (index, (t, v)) in types.iter().zip(values).enumerate() {
        if v.value_type() != *t {
            return Err(CodecError::WrongValueType {
                index,
                got: v.value_type(),
                expected: *t,
            });
        }
        v.encode_into(&mut out);
    }
    Ok(out)
}

/// Splits a comma-separated name list, trimming whitespace and dropping the empty names after
/// trailing commas (ur_rtde ends its lists with one). An empty name inside the list stays (the
/// controller answers `NOT_FOUND` for it).
pub fn split_names(text: &str) -> Vec<String> {
    let mut names: Vec<String> = text.split(',').map(|s| s.trim().to_string()).collect();
    while names.last().is_some_and(|s| s.is_empty()) {
        names.pop();
    }
    names
}

/// Text message severities.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum MessageLevel {
    /// 0: exception.
    Exception,
    /// 1: error.
    Error,
    /// 2: warning.
    Warning,
    /// 3: info.
    Info,
    /// Any other code.
    Other(u8),
}

impl MessageLevel {
    /// From the wire byte.
    pub fn from_code(code: u8) -> Self {
        match code {
            0 => Self::Exception,
            1 => Self::Error,
            2 => Self::Warning,
            3 => Self::Info,
            other => Self::Other(other),
        }
    }

    /// The wire byte.
    pub fn code(self) -> u8 {
        match self {
            Self::Exception => 0,
            Self::Error => 1,
            Self::Warning => 2,
            Self::Info => 3,
            Self::Other(c) => c,
        }
    }
}

/// A decoded RTDE package. Requests and replies of the same type are separate variants because
/// their payloads differ.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Package {
    /// `V` request: the protocol version the client wants.
    RequestProtocolVersion {
        /// Requested version (1 or 2).
        version: u16,
    },
    /// `V` reply.
    ProtocolVersionReply {
        /// Whether the controller accepts it.
        accepted: bool,
    },
    /// `v` request (no payload).
    GetUrcontrolVersion,
    /// `v` reply: the controller software version.
    UrcontrolVersion {
        /// Major (3 CB3, 5 e-Series, 10 PolyScope X).
        major: u32,
        /// Minor.
        minor: u32,
        /// Bug fix.
        bugfix: u32,
        /// Build.
        build: u32,
    },
    /// `M` (v2 layout) in either direction.
    TextMessage {
        /// The message.
        message: String,
        /// Its source.
        source: String,
        /// Severity.
        level: MessageLevel,
    },
    /// `O` request (v2): frequency and field names.
    SetupOutputs {
        /// Requested output frequency, Hz.
        frequency_hz: f64,
        /// Field names in order.
        names: Vec<String>,
    },
    /// `O` reply (v2): recipe id and types.
    SetupOutputsReply {
        /// Output recipe id (0 when refused).
        recipe_id: u8,
        /// One slot per requested name.
        types: Vec<RecipeSlot>,
    },
    /// `I` request: field names.
    SetupInputs {
        /// Field names in order.
        names: Vec<String>,
    },
    /// `I` reply: recipe id and types.
    SetupInputsReply {
        /// Input recipe id (0 when refused).
        recipe_id: u8,
        /// One slot per requested name.
        types: Vec<RecipeSlot>,
    },
    /// `S` request.
    Start,
    /// `S` reply.
    StartReply {
        /// Whether synchronisation started.
        accepted: bool,
    },
    /// `P` request.
    Pause,
    /// `P` reply.
    PauseReply {
        /// Whether synchronisation paused.
        accepted: bool,
    },
    /// `U` in either direction: recipe id and the raw values, to decode with the recipe
    /// ([`decode_values`]).
    Data {
        /// Recipe id.
        recipe_id: u8,
        /// The packed values.
        values: Vec<u8>,
    },
}

fn utf8(kind: char, what: &'static str, bytes: &[u8]) -> Result<String, CodecError> {
    std::str::from_utf8(bytes)
        .map(str::to_string)
        .map_err(|_| CodecError::BadText { kind, what })
}

fn parse_slots(kind: char, bytes: &[u8]) -> Result<Vec<RecipeSlot>, CodecError> {
    let text = utf8(kind, "types", bytes)?;
    split_names(&text).iter().map(|n| RecipeSlot::parse(n)).collect()
}

fn exact(kind: char, payload: &[u8], n: usize) -> Result<(), CodecError> {
    if payload.len() == n {
        Ok(())
    } else {
        Err(CodecError::BadLength {
            kind,
            got: payload.len(),
            expected: n.to_string(),
        })
    }
}

impl Package {
    /// This package's type.
    pub fn package_type(&self) -> PackageType {
        match self {
            Self::RequestProtocolVersion { .. } | Self::ProtocolVersionReply { .. } => {
                PackageType::RequestProtocolVersion
            }
            Self::GetUrcontrolVersion | Self::UrcontrolVersion { .. } => PackageType::GetUrcontrolVersion,
            Self::TextMessage { .. } => PackageType::TextMessage,
            Self::SetupOutputs { .. } | Self::SetupOutputsReply { .. } => PackageType::SetupOutputs,
            Self::SetupInputs { .. } | Self::SetupInputsReply { .. } => PackageType::SetupInputs,
            Self::Start | Self::StartReply { .. } => PackageType::Start,
            Self::Pause | Self::PauseReply { .. } => PackageType::Pause,
            Self::Data { .. } => PackageType::DataPackage,
        }
    }

    /// Decodes a payload of type `code` sent in `direction`.
    pub fn decode(direction: Direction, code: u8, payload: &[u8]) -> Result<Self, CodecError> {
        let ptype = PackageType::from_code(code)?;
        let kind = char::from(code);
        let mut cur = Cursor::new(payload);
        use Direction::{ClientToController as C2S, ControllerToClient as S2C};
        Ok(match (ptype, direction) {
            (PackageType::RequestProtocolVersion, C2S) => {
                exact(kind, payload, 2)?;
                Self::RequestProtocolVersion {
                    version: cur.u16().unwrap_or_default(),
                }
            }
            (PackageType::RequestProtocolVersion, S2C) => {
                exact(kind, payload, 1)?;
                Self::ProtocolVersionReply {
                    accepted: cur.u8().unwrap_or_default() != 0,
                }
            }
            (PackageType::GetUrcontrolVersion, C2S) => {
                exact(kind, payload, 0)?;
                Self::GetUrcontrolVersion
            }
            (PackageType::GetUrcontrolVersion, S2C) => {
                exact(kind, payload, 16)?;
                Self::UrcontrolVersion {
                    major: cur.u32().unwrap_or_default(),
                    minor: cur.u32().unwrap_or_default(),
                    bugfix: cur.u32().unwrap_or_default(),
                    build: cur.u32().unwrap_or_default(),
                }
            }
            (PackageType::TextMessage, _) => {
                let short = || CodecError::BadLength {
                    kind,
                    got: payload.len(),
                    expected: "len, message, len, source, level".into(),
                };
                let mlen = usize::from(cur.u8().ok_or_else(short)?);
                let message = utf8(kind, "message", cur.take(mlen).ok_or_else(short)?)?;
                let slen = usize::from(cur.u8().ok_or_else(short)?);
                let source = utf8(kind, "source", cur.take(slen).ok_or_else(short)?)?;
                let level = MessageLevel::from_code(cur.u8().ok_or_else(short)?);
                if cur.remaining() != 0 {
                    return Err(short());
                }
                Self::TextMessage {
                    message,
                    source,
                    level,
                }
            }
            (PackageType::SetupOutputs, C2S) => {
                let frequency_hz = cur.f64().ok_or_else(|| CodecError::BadLength {
                    kind,
                    got: payload.len(),
                    expected: "at least 8 (double frequency)".into(),
                })?;
                let names = split_names(&utf8(kind, "names", cur.rest())?);
                Self::SetupOutputs { frequency_hz, names }
            }
            (PackageType::SetupOutputs, S2C) | (PackageType::SetupInputs, S2C) => {
                let recipe_id = cur.u8().ok_or_else(|| CodecError::BadLength {
                    kind,
                    got: 0,
                    expected: "at least 1 (recipe id)".into(),
                })?;
                let types = parse_slots(kind, cur.rest())?;
                if ptype == PackageType::SetupOutputs {
                    Self::SetupOutputsReply { recipe_id, types }
                } else {
                    Self::SetupInputsReply { recipe_id, types }
                }
            }
            (PackageType::SetupInputs, C2S) => Self::SetupInputs {
                names: split_names(&utf8(kind, "names", payload)?),
            },
            (PackageType::Start, C2S) => {
                exact(kind, payload, 0)?;
                Self::Start
            }
            (PackageType::Start, S2C) => {
                exact(kind, payload, 1)?;
                Self::StartReply {
                    accepted: payload.first().is_some_and(|b| *b != 0),
                }
            }
            (PackageType::Pause, C2S) => {
                exact(kind, payload, 0)?;
                Self::Pause
            }
            (PackageType::Pause, S2C) => {
                exact(kind, payload, 1)?;
                Self::PauseReply {
                    accepted: payload.first().is_some_and(|b| *b != 0),
                }
            }
            (PackageType::DataPackage, _) => {
                let recipe_id = cur.u8().ok_or_else(|| CodecError::BadLength {
                    kind,
                    got: 0,
                    expected: "at least 1 (recipe id)".into(),
                })?;
                Self::Data {
                    recipe_id,
                    values: cur.rest().to_vec(),
                }
            }
        })
    }

    /// Encodes the whole package, header included.
    pub fn encode(&self) -> Result<Vec<u8>, CodecError> {
        let mut payload = Vec::new();
        match self {
            Self::RequestProtocolVersion { version } => payload.extend_from_slice(&version.to_be_bytes()),
            Self::ProtocolVersionReply { accepted }
            | Self::StartReply { accepted }
            | Self::PauseReply { accepted } => payload.push(u8::from(*accepted)),
            Self::GetUrcontrolVersion | Self::Start | Self::Pause => {}
            Self::UrcontrolVersion {
                major,
                minor,
                bugfix,
                build,
            } => {
                for v in [major, minor, bugfix, build] {
                    payload.extend_from_slice(&v.to_be_bytes());
                }
            }
            Self::TextMessage {
                message,
                source,
                level,
            } => {
                for text in [message, source] {
                    let len = u8::try_from(text.len()).map_err(|_| CodecError::TooLong {
                        kind: 'M',
                        len: text.len(),
                    })?;
                    payload.push(len);
                    payload.extend_from_slice(text.as_bytes());
                }
                payload.push(level.code());
            }
            Self::SetupOutputs { frequency_hz, names } => {
                payload.extend_from_slice(&frequency_hz.to_be_bytes());
                payload.extend_from_slice(names.join(",").as_bytes());
            }
            Self::SetupInputs { names } => payload.extend_from_slice(names.join(",").as_bytes()),
            Self::SetupOutputsReply { recipe_id, types } | Self::SetupInputsReply { recipe_id, types } => {
                payload.push(*recipe_id);
                let text: Vec<&str> = types.iter().map(|t| t.name()).collect();
                payload.extend_from_slice(text.join(",").as_bytes());
            }
            Self::Data { recipe_id, values } => {
                payload.push(*recipe_id);
                payload.extend_from_slice(values);
            }
        }
        frame(self.package_type(), &payload)
    }
}

/// Frames a payload with the RTDE header.
pub fn frame(ptype: PackageType, payload: &[u8]) -> Result<Vec<u8>, CodecError> {
    let len = payload.len() + HEADER_LEN;
    let size = u16::try_from(len).map_err(|_| CodecError::TooLong {
        kind: char::from(ptype.code()),
        len,
    })?;
    let mut out = Vec::with_capacity(len);
    out.extend_from_slice(&size.to_be_bytes());
    out.push(ptype.code());
    out.extend_from_slice(payload);
    Ok(out)
}

/// A raw package cut from the stream: the type byte and the payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawPackage {
    /// The type byte as received (not yet checked).
    pub code: u8,
    /// The payload (package_size − 3 bytes).
    pub payload: Vec<u8>,
}

/// Cuts RTDE packages out of a byte stream: push whatever arrived, then take whole packages.
#[derive(Debug, Default)]
pub struct PackageReader {
    buf: Vec<u8>,
}

impl PackageReader {
    /// An empty reader.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends bytes as received.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes buffered and not yet returned as a package.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// The next whole package, `Ok(None)` when more bytes are needed. A header with a size
    /// below 3 is an error; the stream cannot be resynchronised after it.
    pub fn next_package(&mut self) -> Result<Option<RawPackage>, CodecError> {
        let Some(header) = self.buf.get(..HEADER_LEN) else {
            return Ok(None);
        };
        let size = u16::from_be_bytes([header[0], header[1]]);
        let code = header[2];
        let len = usize::from(size);
        if len < HEADER_LEN {
            return Err(CodecError::BadSize { size });
        }
        if self.buf.len() < len {
            return Ok(None);
        }
        let payload = self.buf.get(HEADER_LEN..len).unwrap_or_default().to_vec();
        self.buf.drain(..len);
        Ok(Some(RawPackage { code, payload }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn protocol_version_request_is_byte_exact() {
        let bytes = Package::RequestProtocolVersion { version: 2 }.encode().ok();
        assert_eq!(bytes.as_deref(), Some(&[0x00, 0x05, 0x56, 0x00, 0x02][..]));
    }

    #[test]
    fn reader_cuts_split_and_joined_packages() {
        let a = Package::Start.encode().unwrap_or_default();
        let b = Package::StartReply { accepted: true }
            .encode()
            .unwrap_or_default();
        let mut stream = a.clone();
        stream.extend_from_slice(&b);
        let mut reader = PackageReader::new();
        let mut got = Vec::new();
        for byte in &stream {
            reader.push(std::slice::from_ref(byte));
            while let Ok(Some(p)) = reader.next_package() {
                got.push(p);
            }
        }
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].code, b'S');
        assert_eq!(got[1].payload, vec![1]);
    }

    #[test]
    fn size_below_header_is_an_error() {
        let mut reader = PackageReader::new();
        reader.push(&[0, 2, b'U']);
        assert_eq!(reader.next_package(), Err(CodecError::BadSize { size: 2 }));
    }

    #[test]
    fn values_round_trip_every_type() {
        let values = vec![
            Value::Bool(true),
            Value::Uint8(7),
            Value::Uint32(0xdead_beef),
            Value::Uint64(u64::MAX - 3),
            Value::Int32(-5),
            Value::Double(-0.25),
            Value::Vector3d([1.0, 2.0, 3.0]),
            Value::Vector6d([1.0, -2.0, 3.0, 4.5, 5.0, 6.0]),
            Value::Vector6Int32([-1, 2, -3, 4, -5, 6]),
            Value::Vector6Uint32([1, 2, 3, 4, 5, u32::MAX]),
        ];
        let types: Vec<ValueType> = values.iter().map(Value::value_type).collect();
        let bytes = encode_values(&types, &values).unwrap_or_default();
        assert_eq!(bytes.len(), 1 + 1 + 4 + 8 + 4 + 8 + 24 + 48 + 24 + 24);
        assert_eq!(decode_values(&types, &bytes).ok(), Some(values));
    }

    #[test]
    fn trailing_comma_names_drop_the_empty_last() {
        assert_eq!(split_names("timestamp,actual_q,"), vec!["timestamp", "actual_q"]);
        assert_eq!(split_names("timestamp"), vec!["timestamp"]);
        // Found by the fuzzer: "a,," must split like its re-encoding "a" (idempotent).
        assert_eq!(split_names("a,,"), vec!["a"]);
        assert_eq!(split_names("a,,b"), vec!["a", "", "b"]);
        assert_eq!(split_names(""), Vec::<String>::new());
    }
}
