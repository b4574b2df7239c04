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
}
