//! pickcell's own control program and the [`RtdeArm`] that drives it.
//!
//! - `pickcell_control.script`: a URScript program (included with `include_str!`) that takes
//!   commands through RTDE input registers and stops the arm when the daemon's heartbeat
//!   register stops changing for `watchdog_s`.
//! - [`registers`]: the register map both sides use.
//! - [`arm`]: [`RtdeArm`], the [`Arm`](crate::arm::Arm) over RTDE + script port + dashboard.

pub mod arm;
pub mod registers;

pub use arm::{RtdeArm, RtdeArmConfig};
pub use registers::RegisterMap;

/// The program's text before its parameters are filled in.
pub const SCRIPT_TEMPLATE: &str = include_str!("pickcell_control.script");

/// The register protocol version the program and [`RtdeArm`] speak.
pub const PROTOCOL_VERSION: u32 = 1;

/// The program's name (`def pickcell_control():`), how the simulator recognises it.
pub const PROGRAM_NAME: &str = "pickcell_control";

/// Parameters filled into the program.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScriptParams {
    /// Register bases.
    pub registers: RegisterMap,
    /// Heartbeat timeout, seconds.
    pub watchdog_s: f64,
    /// Joint deceleration when the watchdog trips, rad/s².
    pub watchdog_decel_rad_s2: f64,
}

fn urscript_float(v: f64) -> String {
    // URScript needs a decimal point to read a float.
    let text = format!("{v}");
    if text.contains(['.', 'e', 'E']) {
        text
    } else {
        format!("{text}.0")
    }
}

/// The program text with its parameters.
pub fn render_script(params: &ScriptParams) -> String {
    SCRIPT_TEMPLATE
        .replace("$IN_INT_BASE", &params.registers.input_int_base.to_string())
        .replace("$IN_DOUBLE_BASE", &params.registers.input_double_base.to_string())
        .replace("$OUT_INT_BASE", &params.registers.output_int_base.to_string())
        .replace("$WATCHDOG_S", &urscript_float(params.watchdog_s))
        .replace("$WATCHDOG_DECEL", &urscript_float(params.watchdog_decel_rad_s2))
        .replace("$PROTOCOL", &PROTOCOL_VERSION.to_string())
}

/// Reads the parameters back from a program text (what the simulator does when it receives
/// one). `None` when the text is not pickcell's program or a parameter is missing.
pub fn parse_script(text: &str) -> Option<ScriptParams> {
    if !text.trim_start().starts_with(&format!("def {PROGRAM_NAME}():")) {
        return None;
    }
    let global = |name: &str| -> Option<f64> {
        let prefix = format!("global {name} = ");
        text.lines()
            .find_map(|l| l.trim().strip_prefix(prefix.as_str()))
            .and_then(|v| v.trim().parse().ok())
    };
    let base = |name: &str| -> Option<u32> {
        global(name)
            .filter(|v| v.fract() == 0.0 && (0.0..48.0).contains(v))
            .map(|v| v as u32)
    };
    Some(ScriptParams {
        registers: RegisterMap {
            input_int_base: base("IN_INT_BASE")?,
            input_double_base: base("IN_DOUBLE_BASE")?,
            output_int_base: base("OUT_INT_BASE")?,
        },
        watchdog_s: global("WATCHDOG_S")?,
        watchdog_decel_rad_s2: global("WATCHDOG_DECEL")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rendered_script_has_no_placeholders_and_parses_back() {
        let params = ScriptParams {
            registers: RegisterMap {
                input_int_base: 30,
                input_double_base: 24,
                output_int_base: 40,
            },
            watchdog_s: 0.25,
            watchdog_decel_rad_s2: 4.0,
        };
        let text = render_script(&params);
        assert!(!text.contains('$'), "placeholder left in the script");
        assert!(text.ends_with("end\n"));
        assert_eq!(parse_script(&text), Some(params));
        assert_eq!(parse_script("def other():\n  sync()\nend\n"), None);
    }

    #[test]
    fn every_block_of_the_script_is_closed_at_its_own_indentation() {
        let mut open: Vec<(usize, String)> = Vec::new();
        for (n, line) in SCRIPT_TEMPLATE.lines().enumerate() {
            let text = line.trim_start();
            let indent = line.len() - text.len();
            if text.starts_with('#') || text.is_empty() {
                continue;
            }
            let opener = ["def ", "thread ", "if ", "while "]
                .iter()
                .any(|k| text.starts_with(k))
                && text.ends_with(':');
            if opener {
                open.push((indent, text.to_string()));
            } else if text == "end" {
                let (at, what) = open
                    .pop()
                    .unwrap_or_else(|| panic!("line {}: 'end' closes nothing", n + 1));
                assert_eq!(
                    at,
                    indent,
                    "line {}: 'end' of '{what}' at another indentation",
                    n + 1
                );
            } else if text.starts_with("elif ") || text == "else:" {
                let (at, what) = open.last().cloned().unwrap_or_default();
                assert!(
                    what.starts_with("if ") && at == indent,
                    "line {}: '{text}' outside its if",
                    n + 1
                );
            }
        }
        assert!(open.is_empty(), "unclosed: {open:?}");
    }

    #[test]
    fn the_script_uses_the_register_map_and_command_codes_of_this_crate() {
        use registers::*;
        let script = SCRIPT_TEMPLATE;
        for needle in [
            format!("hb = in_int({IN_HEARTBEAT})"),
            format!("seq = in_int({IN_SEQ})"),
            format!("cmd = in_int({IN_CMD})"),
            format!("set_standard_digital_out(in_int({IN_ARG0}), in_int({IN_ARG1}) != 0)"),
            format!("move_v = in_double({IN_SPEED})"),
            format!("move_a = in_double({IN_ACCEL})"),
            format!("move_r = in_double({IN_BLEND})"),
            format!("out_int({OUT_ACK}, seq)"),
            format!("out_int({OUT_DONE}, move_seq)"),
            format!("out_int({OUT_STATUS}, STATUS_WATCHDOG)"),
            format!("out_int({OUT_LOOPS}, loops)"),
        ] {
            assert!(script.contains(&needle), "the script lacks '{needle}'");
        }
        for (name, cmd) in [
            ("CMD_MOVEJ", Command::MoveJ),
            ("CMD_MOVEL", Command::MoveL),
            ("CMD_STOPJ", Command::StopJ),
            ("CMD_STOPL", Command::StopL),
            ("CMD_SET_DO", Command::SetDigitalOut),
            ("CMD_SET_TOOL_DO", Command::SetToolDigitalOut),
            ("CMD_SET_TCP", Command::SetTcp),
            ("CMD_SET_PAYLOAD", Command::SetPayload),
        ] {
            assert!(
                script.contains(&format!("global {name} = {}\n", cmd as i32)),
                "{name}"
            );
        }
        for (name, status) in [
            ("STATUS_IDLE", Status::Idle),
            ("STATUS_MOVING", Status::Moving),
            ("STATUS_WATCHDOG", Status::WatchdogTripped),
            ("STATUS_REJECTED", Status::Rejected),
        ] {
            assert!(
                script.contains(&format!("global {name} = {}\n", status as i32)),
                "{name}"
            );
        }
    }
}
