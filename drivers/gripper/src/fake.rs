//! [`FakeGripper`]: a [`Gripper`] for tests of code that uses a gripper. It records every
//! command, reports a settable status, completes motions at once or after a delay, and
//! injects faults: fail the next N calls, a disconnect, a gripper fault.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use crate::{Capabilities, CloseRequest, GripDone, GripHandle, Gripper, GripperError, GripperStatus};

/// A command the fake was given.
#[derive(Debug, Clone, PartialEq)]
pub enum GripperCommand {
    /// [`Gripper::open`].
    Open,
    /// [`Gripper::close`] with its request.
    Close(CloseRequest),
    /// [`Gripper::stop`].
    Stop,
}

#[derive(Debug)]
struct State {
    commands: Vec<GripperCommand>,
    status: GripperStatus,
    capabilities: Capabilities,
    fail_next: usize,
    disconnected: bool,
    fault: Option<String>,
    delay: Option<Duration>,
    holding_after_close: bool,
    closed_width_m: Option<f64>,
}

/// A fake gripper. Motions complete at once (or after [`FakeGripper::set_delay`] on the
/// tokio clock); a close ends holding when [`FakeGripper::set_holding_after_close`] says so.
/// Every command is recorded, including refused ones.
#[derive(Debug, Clone)]
pub struct FakeGripper {
    // Shared with the delayed-completion tasks; short sections, no await.
    state: Arc<Mutex<State>>,
}

impl Default for FakeGripper {
    fn default() -> Self {
        Self::new()
    }
}

impl FakeGripper {
    /// A ready, open fake with a 85 mm stroke, width and force control, object sensing, which
    /// holds something after a close.
    pub fn new() -> Self {
        Self {
            state: Arc::new(Mutex::new(State {
                commands: Vec::new(),
                status: GripperStatus {
                    ready: true,
                    moving: false,
                    width_m: Some(0.085),
                    holding: Some(false),
                    fault: None,
                },
                capabilities: Capabilities {
                    width_control: true,
                    force_control: true,
                    stroke_m: Some(0.085),
                    senses_object: true,
                },
                fail_next: 0,
                disconnected: false,
                fault: None,
                delay: None,
                holding_after_close: true,
                closed_width_m: Some(0.03),
            })),
        }
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        // Plain values: a panicking holder cannot leave them half-updated.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Every command so far, in order.
    pub fn commands(&self) -> Vec<GripperCommand> {
        self.state().commands.clone()
    }

    /// Sets the status [`Gripper::status`] reports (motions update it too).
    pub fn set_status(&self, status: GripperStatus) {
        self.state().status = status;
    }

    /// Sets what [`Gripper::capabilities`] reports; requests beyond them are refused.
    pub fn set_capabilities(&self, capabilities: Capabilities) {
        self.state().capabilities = capabilities;
    }

    /// The next `n` calls fail with [`GripperError::Protocol`].
    pub fn fail_next(&self, n: usize) {
        self.state().fail_next = n;
    }

    /// While true every call fails with [`GripperError::Disconnected`].
    pub fn set_disconnected(&self, disconnected: bool) {
        self.state().disconnected = disconnected;
    }

    /// A gripper fault: motions resolve with [`GripperError::Fault`] and the status shows it.
    pub fn set_fault(&self, fault: Option<String>) {
        let mut state = self.state();
        state.status.fault = fault.clone();
        state.status.ready = fault.is_none();
        state.fault = fault;
    }

    /// Motions take this long (tokio clock); `None`: done at once.
    pub fn set_delay(&self, delay: Option<Duration>) {
        self.state().delay = delay;
    }

    /// Whether a full close ends on an object, and the width it stops at then.
    pub fn set_holding_after_close(&self, holding: bool, width_m: Option<f64>) {
        let mut state = self.state();
        state.holding_after_close = holding;
        state.closed_width_m = width_m;
    }

    /// Records the command and applies the injected call faults.
    fn enter(&self, command: GripperCommand) -> Result<(), GripperError> {
        let mut state = self.state();
        state.commands.push(command);
        if state.disconnected {
            return Err(GripperError::Disconnected {
                peer: "fake gripper".into(),
                reason: "disconnect injected".into(),
            });
        }
        if state.fail_next > 0 {
            state.fail_next -= 1;
            return Err(GripperError::Protocol(
                "failure injected by FakeGripper::fail_next".into(),
            ));
        }
        Ok(())
    }

    fn motion(&self, target_width_m: Option<f64>, holding: bool) -> GripHandle {
        let (delay, fault) = {
            let state = self.state();
            (state.delay, state.fault.clone())
        };
        let finish = {
            let state = Arc::clone(&self.state);
            move || -> Result<GripDone, GripperError> {
                let mut state = state.lock().unwrap_or_else(PoisonError::into_inner);
                if let Some(fault) = fault {
                    return Err(GripperError::Fault(fault));
                }
                state.status.moving = false;
                state.status.width_m = target_width_m;
                state.status.holding = Some(holding);
                Ok(GripDone {
                    width_m: target_width_m,
                    holding: Some(holding),
                })
            }
        };
        match delay {
            None => GripHandle::ready(finish()),
            Some(delay) => {
                self.state().status.moving = true;
                let (handle, completer) = GripHandle::pending();
                tokio::spawn(async move {
                    tokio::time::sleep(delay).await;
                    completer.complete(finish());
                });
                handle
            }
        }
    }
}

impl Gripper for FakeGripper {
    fn capabilities(&self) -> Capabilities {
        self.state().capabilities
    }

    fn open(&self) -> Result<GripHandle, GripperError> {
        self.enter(GripperCommand::Open)?;
        let stroke = self.state().capabilities.stroke_m;
        Ok(self.motion(stroke, false))
    }

    fn close(&self, request: CloseRequest) -> Result<GripHandle, GripperError> {
        self.enter(GripperCommand::Close(request))?;
        let (capabilities, holding, closed_width) = {
            let state = self.state();
            (
                state.capabilities,
                state.holding_after_close,
                state.closed_width_m,
            )
        };
        if (request.width_m.is_some() && !capabilities.width_control)
            || (request.force_n.is_some() && !capabilities.force_control)
        {
            return Err(GripperError::Refused(format!(
                "fake gripper cannot honour {request:?}"
            )));
        }
        let width = match (request.width_m, holding) {
            (_, true) => closed_width,
            (Some(w), false) => Some(w),
            (None, false) => Some(0.0),
        };
        Ok(self.motion(width, holding))
    }

    fn status(&self) -> Result<GripperStatus, GripperError> {
        let state = self.state();
        if state.disconnected {
            return Err(GripperError::Disconnected {
                peer: "fake gripper".into(),
                reason: "disconnect injected".into(),
            });
        }
        Ok(state.status.clone())
    }

    fn stop(&self) -> Result<(), GripperError> {
        self.state().commands.push(GripperCommand::Stop);
        Ok(())
    }
}
