//! [`UrError`]: the errors of the transports in this crate (RTDE, dashboard, script port) and
//! of the simulated controller. The [`Arm`](crate::arm::Arm) trait speaks
//! [`ArmError`](crate::arm::ArmError); `RtdeArm` maps these into it.

use std::time::Duration;

use crate::rtde::codec::CodecError;

/// Errors of the UR transports. Shaped by what the caller does next: `Connect`, `Io`,
/// `Closed`, `Timeout` and `Stale` are worth a retry; the field errors and `Refused` are
/// configuration problems to report; `Protocol` and `Codec` mean the peer is not what we
/// expect.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum UrError {
    /// Could not open the TCP connection.
    #[error("cannot connect to {peer}: {source}")]
    Connect {
        /// The address.
        peer: String,
        /// The socket error.
        #[source]
        source: std::io::Error,
    },
    /// A read or write failed.
    #[error("I/O with {peer}: {source}")]
    Io {
        /// The address.
        peer: String,
        /// The socket error.
        #[source]
        source: std::io::Error,
    },
    /// The peer closed the connection.
    #[error("{peer} closed the connection")]
    Closed {
        /// The address.
        peer: String,
    },
    /// No answer in time.
    #[error("{peer}: no {waiting_for} within {after:?}")]
    Timeout {
        /// The address.
        peer: String,
        /// What we waited for.
        waiting_for: String,
        /// How long.
        after: Duration,
    },
    /// A package that does not decode.
    #[error("{peer}: bad RTDE package: {source}")]
    Codec {
        /// The address.
        peer: String,
        /// What was wrong.
        #[source]
        source: CodecError,
    },
    /// The controller refused the protocol version.
    #[error("{peer} refused RTDE protocol version {version}")]
    VersionRefused {
        /// The address.
        peer: String,
        /// The version asked for.
        version: u16,
    },
    /// The controller answered `NOT_FOUND` for these names.
    #[error("{peer}: RTDE fields not found by the controller: {}", names.join(", "))]
    FieldNotFound {
        /// The address.
        peer: String,
        /// The unknown names.
        names: Vec<String>,
    },
    /// The controller answered `IN_USE` for these input names.
    #[error(
        "{peer}: RTDE input fields already in use by another client or a fieldbus: {} \
         (use the upper register range 24-47, or disable the fieldbus adapter)",
        names.join(", ")
    )]
    FieldInUse {
        /// The address.
        peer: String,
        /// The fields owned by someone else.
        names: Vec<String>,
    },
    /// The controller refused a request (start, pause, a recipe with id 0).
    #[error("{peer} refused {what}")]
    Refused {
        /// The address.
        peer: String,
        /// The request.
        what: String,
    },
    /// The peer answered something this protocol does not allow there.
    #[error("{peer}: {what}")]
    Protocol {
        /// The address.
        peer: String,
        /// What was wrong, with the offending text.
        what: String,
    },
    /// The dashboard answered a command with an unexpected line.
    #[error("{peer}: dashboard command '{command}' answered '{reply}'")]
    DashboardReply {
        /// The address.
        peer: String,
        /// The command sent.
        command: String,
        /// The whole reply line.
        reply: String,
    },
    /// The dashboard refused a state-changing command because the robot is in Local mode.
    #[error("{peer}: '{command}' refused, the robot is in Local mode: '{reply}'")]
    NotInRemoteControl {
        /// The address.
        peer: String,
        /// The command sent.
        command: String,
        /// The whole reply line.
        reply: String,
    },
    /// The output stream stopped: no package for this long.
    #[error("{peer}: RTDE stream stale, no data package for {after:?}")]
    Stale {
        /// The address.
        peer: String,
        /// How long without a package.
        after: Duration,
    },
    /// A value does not fit the recipe or register it is for.
    #[error("bad value for {what}: {reason}")]
    BadValue {
        /// The field, register or recipe.
        what: String,
        /// Why.
        reason: String,
    },
    /// A configuration with problems; each names its key.
    #[error("invalid robot configuration: {}", problems.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("; "))]
    InvalidConfig {
        /// Every problem found.
        problems: Vec<crate::config::ConfigProblem>,
    },
    /// The client's background task has ended.
    #[error("the RTDE client task for {peer} has ended")]
    ClientGone {
        /// The address.
        peer: String,
    },
}
