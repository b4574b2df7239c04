//! Validation problems: each a key and a message, collected so that a config reports every
//! problem at once, before anything is built.

/// One problem found in a config: where and what.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// Dotted key path (`localization.eps_m`), or the TOML location for parse errors.
    pub key: String,
    /// What is wrong.
    pub message: String,
}

/// Collects problems while validating, each with its key.
#[derive(Debug, Default)]
pub struct Problems(Vec<Problem>);

impl Problems {
    /// Records a problem at `key`.
    pub fn push(&mut self, key: impl Into<String>, message: impl Into<String>) {
        self.0.push(Problem {
            key: key.into(),
            message: message.into(),
        });
    }

    /// Records `message` at `key` unless `ok`.
    pub fn check(&mut self, ok: bool, key: &str, message: impl FnOnce() -> String) {
        if !ok {
            self.push(key, message());
        }
    }

    /// Records a problem unless `value` is finite and > 0.
    pub fn positive(&mut self, key: &str, value: f64) {
        self.check(value.is_finite() && value > 0.0, key, || {
            format!("{value} must be a finite number > 0")
        });
    }

    /// Records a problem unless `value` is finite and ≥ 0.
    pub fn non_negative(&mut self, key: &str, value: f64) {
        self.check(value.is_finite() && value >= 0.0, key, || {
            format!("{value} must be a finite number ≥ 0")
        });
    }

    /// Records each message of a section validator that reports `Err(String)` with its key.
    pub fn from_result(&mut self, key: &str, result: Result<(), String>) {
        if let Err(message) = result {
            self.push(key, message);
        }
    }

    /// The problems so far.
    pub fn into_vec(self) -> Vec<Problem> {
        self.0
    }
}
