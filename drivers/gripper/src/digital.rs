//! Pneumatic and vacuum grippers switched by digital outputs through [`DigitalIo`].
//!
//! Seed 2's cell uses a pneumatic gripper: a valve on a robot output closes it, and it has no
//! width or force control. A vacuum cup is the same with suction for "close". The backend
//! drives one output for "grip" and optionally a second one for "release" (the other side of
//! a double-acting valve, or a blow-off pulse for vacuum), each active-high or active-low,
//! waits a settle time for the air, and reads an optional part-present (vacuum switch) input.
//!
//! Settling runs on the tokio clock; the handle resolves after it. [`Gripper::stop`] ends the
//! wait with [`GripperError::Stopped`] but leaves the valves as they are: the air cannot be
//! stopped half way.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::{
    Capabilities, CloseRequest, DigitalIo, GripCompleter, GripDone, GripHandle, Gripper, GripperError,
    GripperStatus,
};

/// Which digital outputs of the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputBank {
    /// Standard (0-7) or configurable (8-15) controller outputs.
    Standard,
    /// Tool outputs (0-1).
    Tool,
}

/// One digital output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputPin {
    /// Which bank.
    pub bank: OutputBank,
    /// Pin number within it.
    pub pin: u8,
}

/// A part-present input (vacuum switch, proximity sensor) on a standard digital input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PresenceInput {
    /// Standard digital input pin.
    pub pin: u8,
    /// True when a high input means a part is present.
    pub active_high: bool,
}

/// The kind of digital gripper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DigitalKind {
    /// Pneumatic fingers: the release output (if any) stays on while open.
    Pneumatic,
    /// Vacuum cup: the release output (if any) is a blow-off pulse of the settle time.
    Vacuum,
}

/// Configuration of a [`DigitalGripper`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DigitalGripperConfig {
    /// Pneumatic or vacuum.
    pub kind: DigitalKind,
    /// The output that grips (closes the fingers, switches suction on).
    pub grip_output: OutputPin,
    /// The output that releases (opens a double-acting valve, blows off), if wired.
    pub release_output: Option<OutputPin>,
    /// True when an output is active when high; false for active-low wiring.
    pub active_high: bool,
    /// How long the air takes after switching, seconds.
    pub settle_s: f64,
    /// A part-present input, if wired.
    pub part_present: Option<PresenceInput>,
}

impl DigitalGripperConfig {
    /// Every invalid key, one error each.
    pub fn problems(&self) -> Vec<GripperError> {
        let mut problems = Vec::new();
        let mut check_pin = |key: &str, pin: &OutputPin| {
            let max = match pin.bank {
                OutputBank::Standard => 15,
                OutputBank::Tool => 1,
            };
            if pin.pin > max {
                problems.push(GripperError::Config {
                    key: format!("{key}.pin"),
                    reason: format!("{:?} outputs are 0-{max}, not {}", pin.bank, pin.pin),
                });
            }
        };
        check_pin("grip_output", &self.grip_output);
        if let Some(release) = &self.release_output {
            check_pin("release_output", release);
            if *release == self.grip_output {
                problems.push(GripperError::Config {
                    key: "release_output".into(),
                    reason: "must differ from grip_output".into(),
                });
            }
        }
        if !(self.settle_s.is_finite() && (0.0..=10.0).contains(&self.settle_s)) {
            problems.push(GripperError::Config {
                key: "settle_s".into(),
                reason: format!("{} s must be within 0-10 s", self.settle_s),
            });
        }
        if let Some(input) = &self.part_present
            && input.pin > 15
        {
            problems.push(GripperError::Config {
                key: "part_present.pin".into(),
                reason: format!("standard inputs are 0-15, not {}", input.pin),
            });
        }
        problems
    }
}

#[derive(Debug, Default)]
struct Pending {
    generation: u64,
    completer: Option<GripCompleter>,
}

/// A pneumatic or vacuum gripper on digital outputs.
#[derive(Debug)]
pub struct DigitalGripper<Io> {
    io: Arc<Io>,
    config: DigitalGripperConfig,
    // The settle wait's completer and which command it belongs to: taken by the settle task
    // or by `stop`, whichever comes first; short sections, no await.
    pending: Arc<Mutex<Pending>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // Plain values: a panicking holder cannot leave them half-updated.
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl<Io: DigitalIo + 'static> DigitalGripper<Io> {
    /// A gripper on `io`. Errors with the first invalid config key.
    pub fn new(io: Arc<Io>, config: DigitalGripperConfig) -> Result<Self, GripperError> {
        if let Some(problem) = config.problems().into_iter().next() {
            return Err(problem);
        }
        Ok(Self {
            io,
            config,
            pending: Arc::new(Mutex::new(Pending::default())),
        })
    }

    fn write(&self, pin: OutputPin, active: bool) -> Result<(), GripperError> {
        let level = active == self.config.active_high;
        match pin.bank {
            OutputBank::Standard => self.io.set_digital_out(pin.pin, level),
            OutputBank::Tool => self.io.set_tool_digital_out(pin.pin, level),
        }
    }

    fn part_present(&self) -> Result<Option<bool>, GripperError> {
        match self.config.part_present {
            Some(input) => Ok(Some(self.io.digital_in(input.pin)? == input.active_high)),
            None => Ok(None),
        }
    }

    fn switch(&self, gripping: bool) -> Result<GripHandle, GripperError> {
        let runtime = tokio::runtime::Handle::try_current().map_err(|_| {
            GripperError::Refused("the digital gripper needs a tokio runtime for its settle time".into())
        })?;
        if gripping {
            if let Some(release) = self.config.release_output {
                self.write(release, false)?;
            }
            self.write(self.config.grip_output, true)?;
        } else {
            self.write(self.config.grip_output, false)?;
            if let Some(release) = self.config.release_output {
                self.write(release, true)?;
            }
        }
        let (handle, completer) = GripHandle::pending();
        let generation = {
            let mut pending = lock(&self.pending);
            if let Some(previous) = pending.completer.take() {
                previous.complete(Err(GripperError::Stopped));
            }
            pending.generation += 1;
            pending.completer = Some(completer);
            pending.generation
        };
        let settle = Duration::from_secs_f64(self.config.settle_s);
        let io = Arc::clone(&self.io);
        let pending = Arc::clone(&self.pending);
        let config = self.config;
        runtime.spawn(async move {
            tokio::time::sleep(settle).await;
            let completer = {
                let mut p = lock(&pending);
                if p.generation != generation {
                    return;
                }
                p.completer.take()
            };
            let Some(completer) = completer else { return };
            // A vacuum blow-off is a pulse: end it once the part has been released.
            let mut outcome = Ok(());
            if !gripping
                && config.kind == DigitalKind::Vacuum
                && let Some(release) = config.release_output
            {
                let level = !config.active_high;
                outcome = match release.bank {
                    OutputBank::Standard => io.set_digital_out(release.pin, level),
                    OutputBank::Tool => io.set_tool_digital_out(release.pin, level),
                };
            }
            let holding = match (outcome, config.part_present) {
                (Err(e), _) => Err(e),
                (Ok(()), Some(input)) => io.digital_in(input.pin).map(|v| Some(v == input.active_high)),
                (Ok(()), None) => Ok(None),
            };
            completer.complete(holding.map(|holding| GripDone {
                width_m: None,
                holding,
            }));
        });
        Ok(handle)
    }
}

impl<Io: DigitalIo + 'static> Gripper for DigitalGripper<Io> {
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            width_control: false,
            force_control: false,
            stroke_m: None,
            senses_object: self.config.part_present.is_some(),
        }
    }

    fn open(&self) -> Result<GripHandle, GripperError> {
        self.switch(false)
    }

    fn close(&self, request: CloseRequest) -> Result<GripHandle, GripperError> {
        if request.width_m.is_some() || request.force_n.is_some() {
            return Err(GripperError::Refused(format!(
                "a {:?} gripper on digital outputs closes fully: no width or force ({request:?})",
                self.config.kind
            )));
        }
        self.switch(true)
    }

    fn status(&self) -> Result<GripperStatus, GripperError> {
        let moving = lock(&self.pending).completer.is_some();
        Ok(GripperStatus {
            ready: true,
            moving,
            width_m: None,
            holding: self.part_present()?,
            fault: None,
        })
    }

    fn stop(&self) -> Result<(), GripperError> {
        let mut pending = lock(&self.pending);
        pending.generation += 1;
        if let Some(completer) = pending.completer.take() {
            completer.complete(Err(GripperError::Stopped));
        }
        Ok(())
    }
}
