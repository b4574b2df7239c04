//! The register map of pickcell's control program: which RTDE input and output registers carry
//! the heartbeat, the command and its arguments, and the program's answers.
//!
//! Offsets are relative to configurable bases (24 by default: the upper range, so that a
//! fieldbus on 0-23 does not collide). The URScript program (`pickcell_control.script`) and the
//! simulated controller read the same offsets.

use serde::{Deserialize, Serialize};

/// Input int offset: the daemon's heartbeat counter (changes every heartbeat period).
pub const IN_HEARTBEAT: u32 = 0;
/// Input int offset: the command sequence number (a new number is a new command).
pub const IN_SEQ: u32 = 1;
/// Input int offset: the command code ([`Command`]).
pub const IN_CMD: u32 = 2;
/// Input int offset: first int argument (a pin).
pub const IN_ARG0: u32 = 3;
/// Input int offset: second int argument (0/1 for off/on).
pub const IN_ARG1: u32 = 4;
/// Input int registers used.
pub const IN_INT_COUNT: u32 = 5;
/// Input double offsets 0-5: joints, pose, TCP offset; mass and cog for a payload; the
/// deceleration of a stop in 0.
pub const IN_VECTOR: u32 = 0;
/// Input double offset: speed of a motion.
pub const IN_SPEED: u32 = 6;
/// Input double offset: acceleration of a motion.
pub const IN_ACCEL: u32 = 7;
/// Input double offset: blend radius of a motion.
pub const IN_BLEND: u32 = 8;
/// Input double registers used.
pub const IN_DOUBLE_COUNT: u32 = 9;

/// Output int offset: the sequence number of the last command the program took.
pub const OUT_ACK: u32 = 0;
/// Output int offset: the sequence number of the last command finished.
pub const OUT_DONE: u32 = 1;
/// Output int offset: the program's status ([`Status`]).
pub const OUT_STATUS: u32 = 2;
/// Output int offset: the program's loop counter (changes every controller cycle while it runs).
pub const OUT_LOOPS: u32 = 3;
/// Output int registers used.
pub const OUT_INT_COUNT: u32 = 4;

/// Command codes in the command register.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum Command {
    /// movej(q, a, v, r).
    MoveJ = 1,
    /// movel(pose, a, v, r).
    MoveL = 2,
    /// stopj(a).
    StopJ = 3,
    /// stopl(a).
    StopL = 4,
    /// set_standard_digital_out(pin, on) (pins 0-7, 8-15 configurable).
    SetDigitalOut = 5,
    /// set_tool_digital_out(pin, on).
    SetToolDigitalOut = 6,
    /// set_tcp(pose).
    SetTcp = 7,
    /// set_payload(mass, cog).
    SetPayload = 8,
}

impl Command {
    /// The command for a register value.
    pub fn from_code(code: i32) -> Option<Self> {
        Some(match code {
            1 => Self::MoveJ,
            2 => Self::MoveL,
            3 => Self::StopJ,
            4 => Self::StopL,
            5 => Self::SetDigitalOut,
            6 => Self::SetToolDigitalOut,
            7 => Self::SetTcp,
            8 => Self::SetPayload,
            _ => return None,
        })
    }
}

/// Program status in the status register.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum Status {
    /// Nothing moving.
    Idle = 0,
    /// A motion runs.
    Moving = 1,
    /// The heartbeat stopped; the program stopped the arm and ended.
    WatchdogTripped = 2,
    /// The last command code was unknown.
    Rejected = 3,
}

impl Status {
    /// The status for a register value.
    pub fn from_code(code: i64) -> Option<Self> {
        Some(match code {
            0 => Self::Idle,
            1 => Self::Moving,
            2 => Self::WatchdogTripped,
            3 => Self::Rejected,
            _ => return None,
        })
    }
}

/// Where the program's registers start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegisterMap {
    /// First input int register (default 24).
    pub input_int_base: u32,
    /// First input double register (default 24).
    pub input_double_base: u32,
    /// First output int register (default 24).
    pub output_int_base: u32,
}

impl Default for RegisterMap {
    fn default() -> Self {
        Self {
            input_int_base: 24,
            input_double_base: 24,
            output_int_base: 24,
        }
    }
}

/// Number of each kind of general-purpose register a controller has (0-47).
pub const REGISTER_COUNT: u32 = 48;

impl RegisterMap {
    /// Every problem with the map, as `(key, message)` pairs (empty when valid).
    pub fn problems(&self) -> Vec<(&'static str, String)> {
        let mut out = Vec::new();
        for (key, base, count) in [
            ("input_int_base", self.input_int_base, IN_INT_COUNT),
            ("input_double_base", self.input_double_base, IN_DOUBLE_COUNT),
            ("output_int_base", self.output_int_base, OUT_INT_COUNT),
        ] {
            if base.saturating_add(count) > REGISTER_COUNT {
                out.push((
                    key,
                    format!(
                        "{base} + {count} registers runs past register {}",
                        REGISTER_COUNT - 1
                    ),
                ));
            }
        }
        out
    }

    /// The RTDE name of input int register `base + offset`.
    pub fn input_int(&self, offset: u32) -> String {
        format!("input_int_register_{}", self.input_int_base + offset)
    }

    /// The RTDE name of input double register `base + offset`.
    pub fn input_double(&self, offset: u32) -> String {
        format!("input_double_register_{}", self.input_double_base + offset)
    }

    /// The RTDE name of output int register `base + offset`.
    pub fn output_int(&self, offset: u32) -> String {
        format!("output_int_register_{}", self.output_int_base + offset)
    }

    /// The names of the command input recipe: the int registers, then the doubles.
    pub fn input_recipe(&self) -> Vec<String> {
        (0..IN_INT_COUNT)
            .map(|i| self.input_int(i))
            .chain((0..IN_DOUBLE_COUNT).map(|i| self.input_double(i)))
            .collect()
    }

    /// The names of the program's output registers.
    pub fn output_names(&self) -> Vec<String> {
        (0..OUT_INT_COUNT).map(|i| self.output_int(i)).collect()
    }
}
