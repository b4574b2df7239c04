//! The simulated UR controller: RTDE (30004), dashboard (29999) and the script ports
//! (30001-30003) on loopback, over one controller state that a 500 Hz tick advances.
//!
//! [`SimController::spawn`] binds every server (port 0 picks a free port) and returns a handle
//! with the bound addresses, fault injection (protective stop now, at a time or on entering a
//! region; emergency stop; dropped connections; a stalled stream; `IN_USE` fields; Local
//! mode) and a shutdown. It recognises two control programs sent to a script port and runs
//! their register protocols: pickcell's own (`def pickcell_control():`) and SDU ur_rtde's
//! (`def rtde_control():`). Other scripts are accepted and end at once.
//!
//! With `robotiq_port` set it also serves the Robotiq 2F URCap socket (63352) through the
//! gripper crate's emulator.
//!
//! Servers bind loopback addresses only (127.0.0.0/8): anything else is refused.

mod dashboard_server;
pub mod motion;
mod rtde_server;
mod script_server;
pub mod state;

use std::collections::{HashMap, HashSet};
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tokio::net::TcpListener;
use tokio::sync::{broadcast, watch};
use tokio::task::JoinHandle;

pub use state::{Program, Region, Runtime, SimState};

use crate::arm::{Joints, RobotMode};
use crate::error::UrError;
use crate::kinematics::DhParams;
use crate::rtde::ControllerVersion;
use pickcell_gripper::robotiq::emulator::{EmulatorConfig, RobotiqEmulator};

/// A fault to inject at a controller time.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Fault {
    /// A protective stop.
    ProtectiveStop,
    /// An emergency stop (the arm powers off).
    EmergencyStop,
    /// Every open connection is closed by the controller.
    DropConnections,
    /// The RTDE output stream sends nothing for this long (the sockets stay open).
    StallStream {
        /// How long.
        duration: Duration,
    },
    /// The pendant switches to Local control (new dashboard connections refuse commands).
    LocalMode,
    /// The pendant switches to Remote control.
    RemoteMode,
}

impl std::str::FromStr for Fault {
    type Err = String;

    /// `protective-stop`, `estop`, `drop`, `stall:<seconds>`, `local`, `remote`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "protective-stop" => Self::ProtectiveStop,
            "estop" => Self::EmergencyStop,
            "drop" => Self::DropConnections,
            "local" => Self::LocalMode,
            "remote" => Self::RemoteMode,
            other => {
                let secs = other
                    .strip_prefix("stall:")
                    .and_then(|v| v.parse::<f64>().ok())
                    .filter(|v| v.is_finite() && *v >= 0.0)
                    .ok_or_else(|| {
                        format!(
                            "unknown fault '{other}' (protective-stop, estop, drop, stall:<s>, local, remote)"
                        )
                    })?;
                Self::StallStream {
                    duration: Duration::from_secs_f64(secs),
                }
            }
        })
    }
}

/// A fault and the controller time it happens at.
#[derive(Debug, Clone, PartialEq)]
pub struct ScheduledFault {
    /// Controller time, seconds since start.
    pub at_s: f64,
    /// What happens.
    pub fault: Fault,
}

impl std::str::FromStr for ScheduledFault {
    type Err = String;

    /// `<fault>@<seconds>`, e.g. `protective-stop@2.5`, `stall:1.0@3`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (fault, at) = s
            .rsplit_once('@')
            .ok_or_else(|| format!("fault '{s}' needs '@<seconds>'"))?;
        let at_s = at
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v >= 0.0)
            .ok_or_else(|| format!("fault '{s}': '{at}' is not a time in seconds"))?;
        Ok(Self {
            at_s,
            fault: fault.parse()?,
        })
    }
}

/// How the simulated controller is set up.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Loopback address to bind.
    pub host: IpAddr,
    /// RTDE port (0: any free port).
    pub rtde_port: u16,
    /// Dashboard port.
    pub dashboard_port: u16,
    /// Primary interface port.
    pub primary_port: u16,
    /// Secondary interface port.
    pub secondary_port: u16,
    /// Real-time interface port.
    pub realtime_port: u16,
    /// Arm model: its DH parameters.
    pub dh: DhParams,
    /// Model name for `get robot model`.
    pub model_name: String,
    /// Controller version (`v`, `PolyscopeVersion`); major 3 means CB3 (125 Hz).
    pub version: ControllerVersion,
    /// Serial number for `get serial number`.
    pub serial_number: String,
    /// Joints at start.
    pub initial_q: Joints,
    /// Robot mode at start (`PowerOff` as a real controller boots; `Running` for tests).
    pub initial_mode: RobotMode,
    /// Remote control at start.
    pub remote_control: bool,
    /// Programs `load` finds (`.urp` paths).
    pub programs: Vec<String>,
    /// How long after a protective stop `unlock protective stop` is refused (5 s on a robot).
    pub unlock_delay: Duration,
    /// How long `power on` takes to reach IDLE.
    pub boot_time: Duration,
    /// Faults at given times.
    pub faults: Vec<ScheduledFault>,
    /// A protective stop when the TCP enters this box.
    pub stop_region: Option<Region>,
    /// Input fields that answer `IN_USE` (a fieldbus owns them).
    pub in_use_fields: Vec<String>,
    /// Stop by itself after this long.
    pub duration: Option<Duration>,
    /// Serve a Robotiq 2F URCap socket emulator on this port (63352 on a robot; 0: any free
    /// port; `None`: no gripper).
    pub robotiq_port: Option<u16>,
    /// The emulated gripper.
    pub robotiq: EmulatorConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            host: IpAddr::V4(Ipv4Addr::LOCALHOST),
            rtde_port: 0,
            dashboard_port: 0,
            primary_port: 0,
            secondary_port: 0,
            realtime_port: 0,
            dh: DhParams::UR5E,
            model_name: "UR5".into(),
            version: ControllerVersion {
                major: 5,
                minor: 11,
                bugfix: 1,
                build: 108_318,
            },
            serial_number: "20185500020".into(),
            initial_q: [0.0, -1.571, 1.571, -1.571, -1.571, 0.0],
            initial_mode: RobotMode::PowerOff,
            remote_control: true,
            programs: vec!["/programs/pickcell.urp".into()],
            unlock_delay: Duration::from_secs(5),
            boot_time: Duration::from_millis(100),
            faults: Vec::new(),
            stop_region: None,
            in_use_fields: Vec::new(),
            duration: None,
            robotiq_port: Some(0),
            robotiq: EmulatorConfig::default(),
        }
    }
}

impl SimConfig {
    /// The standard ports (30004, 29999, 30001-30003) on `host`, for other RTDE clients.
    pub fn standard_ports(mut self, host: IpAddr) -> Self {
        self.host = host;
        self.rtde_port = 30004;
        self.dashboard_port = 29999;
        self.primary_port = 30001;
        self.secondary_port = 30002;
        self.realtime_port = 30003;
        self.robotiq_port = Some(63352);
        self
    }

    /// Starts powered with brakes released (RUNNING), as tests usually want.
    pub fn running(mut self) -> Self {
        self.initial_mode = RobotMode::Running;
        self
    }

    /// The controller's cycle: 500 Hz from major 5 on, 125 Hz on CB3.
    pub fn rate_hz(&self) -> f64 {
        self.version.max_frequency_hz()
    }
}

/// The addresses the servers are bound to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimAddresses {
    /// RTDE.
    pub rtde: SocketAddr,
    /// Dashboard.
    pub dashboard: SocketAddr,
    /// Primary interface.
    pub primary: SocketAddr,
    /// Secondary interface.
    pub secondary: SocketAddr,
    /// Real-time interface.
    pub realtime: SocketAddr,
    /// The Robotiq URCap socket emulator, when served.
    pub robotiq: Option<SocketAddr>,
}

/// Fault switches and RTDE field ownership, beside the state.
#[derive(Debug, Default)]
struct Switches {
    stall_until: Option<Instant>,
    in_use: HashSet<String>,
    /// Input field → the RTDE connection that owns it.
    owners: HashMap<String, u64>,
}

#[derive(Debug)]
struct Shared {
    /// The controller state. A std mutex: every section is short and has no `.await`.
    state: Mutex<SimState>,
    /// Fault switches. A std mutex for the same reason.
    switches: Mutex<Switches>,
    config: SimConfig,
    ticks: broadcast::Sender<Arc<SimState>>,
    drop_epoch: watch::Sender<u64>,
    shutdown: watch::Sender<bool>,
    next_conn: AtomicU64,
    /// The controller's log (program starts and stops, faults), newest last, at most 256.
    /// A std mutex: short sections, no `.await`.
    log: Mutex<std::collections::VecDeque<String>>,
}

impl Shared {
    fn state(&self) -> MutexGuard<'_, SimState> {
        // A panic while holding the lock would poison it; the state is plain data, keep going.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn switches(&self) -> MutexGuard<'_, Switches> {
        self.switches.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn drop_connections(&self) {
        self.drop_epoch.send_modify(|e| *e += 1);
    }

    fn apply(&self, fault: &Fault) {
        tracing::info!(?fault, "pickcell-ursim: injecting fault");
        match fault {
            Fault::ProtectiveStop => self.state().protective_stop("injected"),
            Fault::EmergencyStop => self.state().emergency_stop(),
            Fault::DropConnections => self.drop_connections(),
            Fault::StallStream { duration } => self.switches().stall_until = Some(Instant::now() + *duration),
            Fault::LocalMode => self.state().remote_control = false,
            Fault::RemoteMode => self.state().remote_control = true,
        }
    }

    fn conn_id(&self) -> u64 {
        self.next_conn.fetch_add(1, Ordering::Relaxed)
    }
}

/// A running simulated controller. Dropping it stops every server.
#[derive(Debug)]
pub struct SimController {
    shared: Arc<Shared>,
    robotiq: Option<RobotiqEmulator>,
    addresses: SimAddresses,
    tasks: Vec<JoinHandle<()>>,
    done: watch::Receiver<bool>,
}

async fn bind(host: IpAddr, port: u16, what: &str) -> Result<TcpListener, UrError> {
    let addr = SocketAddr::new(host, port);
    TcpListener::bind(addr).await.map_err(|source| UrError::Connect {
        peer: format!("{what} {addr} (bind)"),
        source,
    })
}

impl SimController {
    /// Binds every server and starts the controller's tick.
    pub async fn spawn(config: SimConfig) -> Result<Self, UrError> {
        if !config.host.is_loopback() {
            return Err(UrError::BadValue {
                what: "sim host".into(),
                reason: format!(
                    "{} is not a loopback address; the simulator serves 127.0.0.0/8 only",
                    config.host
                ),
            });
        }
        let rate = config.rate_hz();
        let mut state =
            SimState::new(config.dh, config.initial_q, config.initial_mode, rate).map_err(|e| {
                UrError::BadValue {
                    what: "sim DH parameters".into(),
                    reason: e.to_string(),
                }
            })?;
        state.remote_control = config.remote_control;
        state.stop_region = config.stop_region;
        let rtde = bind(config.host, config.rtde_port, "RTDE").await?;
        let dashboard = bind(config.host, config.dashboard_port, "dashboard").await?;
        let primary = bind(config.host, config.primary_port, "primary").await?;
        let secondary = bind(config.host, config.secondary_port, "secondary").await?;
        let realtime = bind(config.host, config.realtime_port, "real-time").await?;
        let local = |l: &TcpListener, what: &str| {
            l.local_addr().map_err(|source| UrError::Io {
                peer: format!("{what} listener"),
                source,
            })
        };
        let addresses = SimAddresses {
            rtde: local(&rtde, "RTDE")?,
            dashboard: local(&dashboard, "dashboard")?,
            primary: local(&primary, "primary")?,
            secondary: local(&secondary, "secondary")?,
            realtime: local(&realtime, "real-time")?,
            robotiq: None,
        };
        let mut addresses = addresses;
        let robotiq = match config.robotiq_port {
            Some(port) => {
                let addr = SocketAddr::new(config.host, port);
                let emulator = RobotiqEmulator::spawn(addr, config.robotiq.clone())
                    .await
                    .map_err(|source| UrError::Connect {
                        peer: format!("Robotiq emulator {addr} (bind)"),
                        source,
                    })?;
                addresses.robotiq = Some(emulator.local_addr());
                Some(emulator)
            }
            None => None,
        };
        let switches = Switches {
            in_use: config.in_use_fields.iter().cloned().collect(),
            ..Switches::default()
        };
        let (ticks, _) = broadcast::channel(1024);
        let (drop_epoch, _) = watch::channel(0);
        let (shutdown, done) = watch::channel(false);
        let shared = Arc::new(Shared {
            state: Mutex::new(state),
            switches: Mutex::new(switches),
            config,
            ticks,
            drop_epoch,
            shutdown,
            next_conn: AtomicU64::new(1),
            log: Mutex::new(std::collections::VecDeque::new()),
        });
        let tasks = vec![
            tokio::spawn(rtde_server::serve(shared.clone(), rtde)),
            tokio::spawn(dashboard_server::serve(shared.clone(), dashboard)),
            tokio::spawn(script_server::serve(
                shared.clone(),
                primary,
                script_server::Port::Primary,
            )),
            tokio::spawn(script_server::serve(
                shared.clone(),
                secondary,
                script_server::Port::Secondary,
            )),
            tokio::spawn(script_server::serve(
                shared.clone(),
                realtime,
                script_server::Port::Realtime,
            )),
        ];
        let ticker = shared.clone();
        std::thread::Builder::new()
            .name("ursim-tick".into())
            .spawn(move || tick_loop(ticker))
            .map_err(|source| UrError::Io {
                peer: "the controller tick thread".into(),
                source,
            })?;
        tracing::info!(?addresses, "pickcell-ursim listening");
        Ok(Self {
            shared,
            robotiq,
            addresses,
            tasks,
            done,
        })
    }

    /// The bound addresses.
    pub fn addresses(&self) -> SimAddresses {
        self.addresses
    }

    /// The Robotiq gripper emulator, when served (its snapshot, objects between the fingers).
    pub fn robotiq(&self) -> Option<&RobotiqEmulator> {
        self.robotiq.as_ref()
    }

    /// A copy of the controller state now.
    pub fn state(&self) -> SimState {
        self.shared.state().clone()
    }

    /// The controller's log so far (program starts and stops, faults, refused scripts).
    pub fn log(&self) -> Vec<String> {
        self.shared
            .log
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .iter()
            .cloned()
            .collect()
    }

    /// Runs `f` on the state under the lock (keep it short): set inputs, move the arm by hand.
    pub fn with_state<R>(&self, f: impl FnOnce(&mut SimState) -> R) -> R {
        f(&mut self.shared.state())
    }

    /// Injects a fault now.
    pub fn inject(&self, fault: Fault) {
        self.shared.apply(&fault);
    }

    /// A protective stop now.
    pub fn protective_stop(&self) {
        self.inject(Fault::ProtectiveStop);
    }

    /// An emergency stop now.
    pub fn emergency_stop(&self) {
        self.inject(Fault::EmergencyStop);
    }

    /// Releases the emergency-stop button (the arm stays powered off).
    pub fn release_emergency_stop(&self) {
        self.shared.state().release_emergency_stop();
    }

    /// Closes every open connection.
    pub fn drop_connections(&self) {
        self.inject(Fault::DropConnections);
    }

    /// Stops the RTDE stream for `duration`.
    pub fn stall_stream(&self, duration: Duration) {
        self.inject(Fault::StallStream { duration });
    }

    /// Marks input fields as owned by a fieldbus (`IN_USE` from now on).
    pub fn set_in_use(&self, fields: &[&str]) {
        self.shared
            .switches()
            .in_use
            .extend(fields.iter().map(|f| f.to_string()));
    }

    /// Switches Remote (true) or Local (false) control.
    pub fn set_remote_control(&self, remote: bool) {
        self.inject(if remote {
            Fault::RemoteMode
        } else {
            Fault::LocalMode
        });
    }

    /// Sets a digital input (0-7 standard, 8-15 configurable, 16-17 tool).
    pub fn set_digital_input(&self, pin: u8, on: bool) {
        if pin < 64 {
            let mut s = self.shared.state();
            s.digital_in = if on {
                s.digital_in | (1 << pin)
            } else {
                s.digital_in & !(1 << pin)
            };
        }
    }

    /// Schedules a fault at a controller time.
    pub fn schedule(&self, fault: ScheduledFault) {
        self.shared.state().scheduled.push(fault);
    }

    /// Waits until the configured duration has passed or [`SimController::shutdown`] ran.
    pub async fn wait(&self) {
        let mut done = self.done.clone();
        let _ = done.wait_for(|d| *d).await;
    }

    /// Stops every server and the tick.
    pub async fn shutdown(mut self) {
        let _ = self.shared.shutdown.send(true);
        if let Some(r) = self.robotiq.take() {
            r.shutdown().await;
        }
        for task in self.tasks.drain(..) {
            task.abort();
            let _ = task.await;
        }
    }
}

impl Drop for SimController {
    fn drop(&mut self) {
        let _ = self.shared.shutdown.send(true);
        for task in &self.tasks {
            task.abort();
        }
    }
}

/// The controller's cycle, on its own OS thread so that it keeps time however busy the
/// tokio workers are: it sleeps to absolute deadlines, and a tick it could not run in time is
/// skipped, not caught up in a burst (controller time then runs slow on a starved machine, but
/// the program never sees a burst of cycles without the inputs that arrived meanwhile, which
/// would trip a heartbeat watchdog unfairly).
fn tick_loop(shared: Arc<Shared>) {
    let period = Duration::from_secs_f64(1.0 / shared.config.rate_hz());
    let started = Instant::now();
    let mut deadline = started + period;
    let shutdown = shared.shutdown.subscribe();
    let mut faults = shared.config.faults.clone();
    loop {
        let now = Instant::now();
        if now < deadline {
            std::thread::sleep(deadline - now);
        }
        if *shutdown.borrow() {
            return;
        }
        // Next deadline: one period on, or the next period boundary if we are already past it.
        deadline += period;
        let now = Instant::now();
        if now > deadline {
            let behind = (now - deadline).as_secs_f64() / period.as_secs_f64();
            deadline += period.mul_f64(behind.ceil());
        }
        let snapshot = {
            let mut state = shared.state();
            state.tick();
            let now = state.time_s;
            // Keep the log out of the per-tick snapshot.
            let messages = std::mem::take(&mut state.messages);
            faults.append(&mut state.scheduled);
            let (due, later): (Vec<_>, Vec<_>) = faults.drain(..).partition(|f| f.at_s <= now);
            faults = later;
            drop(state);
            if !messages.is_empty() {
                let mut log = shared.log.lock().unwrap_or_else(|p| p.into_inner());
                log.extend(messages);
                while log.len() > 256 {
                    log.pop_front();
                }
            }
            for f in &due {
                shared.apply(&f.fault);
            }
            Arc::new(shared.state().clone())
        };
        let _ = shared.ticks.send(snapshot);
        if shared.config.duration.is_some_and(|d| started.elapsed() >= d) {
            tracing::info!("pickcell-ursim: duration reached, stopping");
            let _ = shared.shutdown.send(true);
            return;
        }
    }
}
