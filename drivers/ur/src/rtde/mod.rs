//! RTDE, UR's Real-Time Data Exchange (TCP 30004).
//!
//! - [`codec`]: framing, package and value types, a parser that never panics.
//! - [`fields`]: the controller's field table (names, types, directions).
//! - [`connection`]: one RTDE connection with the request/reply handshake (tokio).
//! - [`client`]: a long-lived client task: output stream, input recipes, stale-stream
//!   detection and reconnect with capped backoff.

pub mod client;
pub mod codec;
pub mod connection;
pub mod fields;

pub use client::{LinkStatus, RtdeClient, RtdeClientConfig, RtdeStats};
pub use codec::{Value, ValueType};
pub use connection::{ControllerVersion, InputRecipe, OutputData, OutputRecipe, RtdeConnection, TextMessage};
