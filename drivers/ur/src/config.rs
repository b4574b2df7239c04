//! [`RobotConfig`]: the robot section of pickcell's configuration, with units in the names,
//! unknown keys refused, and [`RobotConfig::validate`] reporting every problem with its key.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::control::{RegisterMap, RtdeArmConfig};
use crate::error::UrError;
use crate::kinematics::DhParams;

/// One problem found in a configuration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigProblem {
    /// The key, dotted for nested tables (`registers.input_int_base`).
    pub key: String,
    /// What is wrong, with the value.
    pub message: String,
}

impl std::fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.key, self.message)
    }
}

fn default_rtde_port() -> u16 {
    30004
}
fn default_dashboard_port() -> u16 {
    29999
}
fn default_script_port() -> u16 {
    30002
}
fn default_model() -> String {
    "ur5e".into()
}
fn default_watchdog_s() -> f64 {
    0.5
}
fn default_watchdog_decel() -> f64 {
    3.0
}
fn default_heartbeat_period_s() -> f64 {
    0.02
}
fn default_connect_timeout_s() -> f64 {
    2.0
}
fn default_motion_timeout_s() -> f64 {
    120.0
}
fn default_program_start_timeout_s() -> f64 {
    5.0
}
fn default_stale_periods() -> u32 {
    100
}

/// How to reach and drive the robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Controller address (IP or host name).
    pub host: String,
    /// RTDE port.
    #[serde(default = "default_rtde_port")]
    pub rtde_port: u16,
    /// Dashboard port.
    #[serde(default = "default_dashboard_port")]
    pub dashboard_port: u16,
    /// Script port the control program is sent to (30002 secondary, 30003 real-time).
    #[serde(default = "default_script_port")]
    pub script_port: u16,
    /// Arm model: ur3, ur3e, ur5, ur5e, ur10, ur10e, ur16e.
    #[serde(default = "default_model")]
    pub model: String,
    /// Register bases of the control program (24 by default).
    #[serde(default)]
    pub registers: RegisterMap,
    /// RTDE output rate, Hz; absent: the controller's (500 e-Series, 125 CB3).
    #[serde(default)]
    pub output_rate_hz: Option<f64>,
    /// The program stops the arm when the heartbeat has not changed for this long.
    #[serde(default = "default_watchdog_s")]
    pub watchdog_s: f64,
    /// Joint deceleration of the watchdog stop, rad/s².
    #[serde(default = "default_watchdog_decel")]
    pub watchdog_decel_rad_s2: f64,
    /// Heartbeat period.
    #[serde(default = "default_heartbeat_period_s")]
    pub heartbeat_period_s: f64,
    /// TCP connect limit.
    #[serde(default = "default_connect_timeout_s")]
    pub connect_timeout_s: f64,
    /// Limit for each protocol reply.
    #[serde(default = "default_connect_timeout_s")]
    pub reply_timeout_s: f64,
    /// Longest motion before its handle times out.
    #[serde(default = "default_motion_timeout_s")]
    pub motion_timeout_s: f64,
    /// How long the control program may take to start.
    #[serde(default = "default_program_start_timeout_s")]
    pub program_start_timeout_s: f64,
    /// Robot state is stale after this many output periods without a package.
    #[serde(default = "default_stale_periods")]
    pub stale_periods: u32,
}

impl RobotConfig {
    /// The defaults for a robot at `host`.
    pub fn new(host: impl Into<String>) -> Self {
        Self {
            host: host.into(),
            rtde_port: default_rtde_port(),
            dashboard_port: default_dashboard_port(),
            script_port: default_script_port(),
            model: default_model(),
            registers: RegisterMap::default(),
            output_rate_hz: None,
            watchdog_s: default_watchdog_s(),
            watchdog_decel_rad_s2: default_watchdog_decel(),
            heartbeat_period_s: default_heartbeat_period_s(),
            connect_timeout_s: default_connect_timeout_s(),
            reply_timeout_s: default_connect_timeout_s(),
            motion_timeout_s: default_motion_timeout_s(),
            program_start_timeout_s: default_program_start_timeout_s(),
            stale_periods: default_stale_periods(),
        }
    }

    /// Every problem, each with its key (empty when valid).
    pub fn problems(&self) -> Vec<ConfigProblem> {
        let mut out = Vec::new();
        let mut bad = |key: &str, message: String| {
            out.push(ConfigProblem {
                key: key.to_string(),
                message,
            })
        };
        if self.host.trim().is_empty() {
            bad("host", "must not be empty".into());
        }
        for (key, port) in [
            ("rtde_port", self.rtde_port),
            ("dashboard_port", self.dashboard_port),
            ("script_port", self.script_port),
        ] {
            if port == 0 {
                bad(key, "must not be 0".into());
            }
        }
        if self.rtde_port == self.dashboard_port
            || self.rtde_port == self.script_port
            || self.dashboard_port == self.script_port
        {
            bad(
                "script_port",
                format!(
                    "rtde_port {}, dashboard_port {} and script_port {} must differ",
                    self.rtde_port, self.dashboard_port, self.script_port
                ),
            );
        }
        let cb3 = match DhParams::by_name(&self.model) {
            Some(_) => !self.model.to_ascii_lowercase().ends_with('e'),
            None => {
                bad(
                    "model",
                    format!(
                        "'{}' is not one of ur3, ur3e, ur5, ur5e, ur10, ur10e, ur16e",
                        self.model
                    ),
                );
                false
            }
        };
        for (key, message) in self.registers.problems() {
            bad(&format!("registers.{key}"), message);
        }
        if let Some(rate) = self.output_rate_hz {
            let max = if cb3 { 125.0 } else { 500.0 };
            if !(rate.is_finite() && rate > 0.0 && rate <= max) {
                bad(
                    "output_rate_hz",
                    format!("{rate} is outside (0, {max}] for {}", self.model),
                );
            }
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        for (key, value) in [
            ("watchdog_s", self.watchdog_s),
            ("watchdog_decel_rad_s2", self.watchdog_decel_rad_s2),
            ("heartbeat_period_s", self.heartbeat_period_s),
            ("connect_timeout_s", self.connect_timeout_s),
            ("reply_timeout_s", self.reply_timeout_s),
            ("motion_timeout_s", self.motion_timeout_s),
            ("program_start_timeout_s", self.program_start_timeout_s),
        ] {
            if !positive(value) {
                bad(key, format!("{value} must be a positive number"));
            }
        }
        if positive(self.watchdog_s)
            && positive(self.heartbeat_period_s)
            && self.watchdog_s < 3.0 * self.heartbeat_period_s
        {
            bad(
                "watchdog_s",
                format!(
                    "{} s is less than three heartbeat periods ({} s): the watchdog would trip on jitter",
                    self.watchdog_s, self.heartbeat_period_s
                ),
            );
        }
        if self.stale_periods == 0 {
            bad("stale_periods", "must be at least 1".into());
        }
        out
    }

    /// Checks every rule; the error lists all problems.
    pub fn validate(&self) -> Result<(), UrError> {
        let problems = self.problems();
        if problems.is_empty() {
            Ok(())
        } else {
            Err(UrError::InvalidConfig { problems })
        }
    }

    /// The DH parameters of the model (`None` for an unknown model; validate first).
    pub fn dh(&self) -> Option<DhParams> {
        DhParams::by_name(&self.model)
    }

    /// `host:port` of the dashboard.
    pub fn dashboard_addr(&self) -> String {
        format!("{}:{}", self.host, self.dashboard_port)
    }

    /// The [`RtdeArm`](crate::control::RtdeArm) configuration (validate first).
    pub fn arm_config(&self) -> RtdeArmConfig {
        let secs = |v: f64| Duration::from_secs_f64(if v.is_finite() && v > 0.0 { v } else { 1.0 });
        let mut cfg = RtdeArmConfig::new(self.host.clone());
        cfg.rtde_port = self.rtde_port;
        cfg.script_port = self.script_port;
        cfg.registers = self.registers;
        cfg.frequency_hz = self.output_rate_hz;
        cfg.watchdog_s = self.watchdog_s;
        cfg.watchdog_decel_rad_s2 = self.watchdog_decel_rad_s2;
        cfg.heartbeat_period = secs(self.heartbeat_period_s);
        cfg.connect_timeout = secs(self.connect_timeout_s);
        cfg.reply_timeout = secs(self.reply_timeout_s);
        cfg.motion_timeout = secs(self.motion_timeout_s);
        cfg.program_start_timeout = secs(self.program_start_timeout_s);
        cfg.stale_periods = self.stale_periods;
        cfg
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        assert_eq!(RobotConfig::new("127.0.0.1").problems(), vec![]);
    }

    #[test]
    fn every_problem_is_reported_with_its_key() {
        let mut c = RobotConfig::new("");
        c.model = "ur7".into();
        c.registers.input_double_base = 40;
        c.output_rate_hz = Some(1000.0);
        c.watchdog_s = 0.01;
        c.reply_timeout_s = f64::NAN;
        c.stale_periods = 0;
        c.script_port = c.rtde_port;
        let keys: Vec<String> = c.problems().into_iter().map(|p| p.key).collect();
        assert_eq!(
            keys,
            [
                "host",
                "script_port",
                "model",
                "registers.input_double_base",
                "output_rate_hz",
                "reply_timeout_s",
                "watchdog_s",
                "stale_periods"
            ]
        );
        let err = c.validate().expect_err("invalid").to_string();
        assert!(
            err.contains("registers.input_double_base: 40 + 9 registers"),
            "{err}"
        );
    }

    #[test]
    fn cb3_models_cap_the_rate_at_125_hz() {
        let mut c = RobotConfig::new("10.0.0.2");
        c.model = "ur5".into();
        c.output_rate_hz = Some(500.0);
        assert_eq!(c.problems().len(), 1);
        c.output_rate_hz = Some(125.0);
        assert!(c.problems().is_empty());
    }

    #[test]
    fn unknown_keys_are_refused() {
        let text = r#"{"host": "10.0.0.2", "watchdog": 0.5}"#;
        let err = serde_json::from_str::<RobotConfig>(text)
            .expect_err("unknown key")
            .to_string();
        assert!(err.contains("watchdog"), "{err}");
        let ok: RobotConfig = serde_json::from_str(r#"{"host": "10.0.0.2", "registers": {"input_int_base": 30, "input_double_base": 30, "output_int_base": 30}}"#)
            .expect("parses");
        assert_eq!(ok.registers.input_int_base, 30);
        assert_eq!(ok.rtde_port, 30004);
    }
}
