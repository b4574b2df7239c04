//! `pickcell robot …`: talk to a UR controller (or `pickcell-ursim`) from the command line:
//! status, power on/off, moveJ/moveL through pickcell's control program, stop, unlock a
//! protective stop.
//!
//! ```text
//! pickcell robot --host 127.0.0.1 status
//! pickcell robot --host 127.0.0.1 power-on
//! pickcell robot --host 127.0.0.1 move-j 0 -1.57 1.57 -1.57 -1.57 0 --speed 0.5
//! pickcell robot --host 127.0.0.1 move-l -0.49 -0.13 0.49 0 3.14 0 --speed 0.1
//! pickcell robot --host 127.0.0.1 stop
//! pickcell robot --host 127.0.0.1 gripper close --width-m 0.02
//! ```

use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{Args, Subcommand};
use pickcell_gripper::robotiq::{RobotiqConfig, RobotiqGripper};
use pickcell_gripper::{CloseRequest, Gripper};
use pickcell_ur::arm::{Arm, MotionParams, RobotMode};
use pickcell_ur::config::RobotConfig;
use pickcell_ur::control::RtdeArm;
use pickcell_ur::dashboard::DashboardClient;
use pickcell_ur::rtde::{RtdeClient, RtdeClientConfig};

/// Where the robot is, and what to do.
#[derive(Debug, Args)]
pub struct RobotArgs {
    /// Cell config whose `[safety]` limits every motion passes (default: the embedded one).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Controller address.
    #[arg(long)]
    pub host: String,
    /// RTDE port.
    #[arg(long, default_value_t = 30004)]
    pub rtde_port: u16,
    /// Dashboard port.
    #[arg(long, default_value_t = 29999)]
    pub dashboard_port: u16,
    /// Script port for the control program.
    #[arg(long, default_value_t = 30002)]
    pub script_port: u16,
    /// Arm model.
    #[arg(long, default_value = "ur5e")]
    pub model: String,
    /// The command.
    #[command(subcommand)]
    pub command: RobotCommand,
}

/// `pickcell robot` commands.
#[derive(Debug, Subcommand)]
pub enum RobotCommand {
    /// Robot, safety and program state, joints and TCP pose.
    Status {
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Power on and release the brakes (waits for RUNNING).
    PowerOn {
        /// Power on only, keep the brakes.
        #[arg(long)]
        keep_brakes: bool,
        /// Longest wait for each step, seconds.
        #[arg(long, default_value_t = 30.0)]
        timeout_s: f64,
    },
    /// Power off.
    PowerOff,
    /// Move in joint space to six joint angles (radians).
    MoveJ {
        /// Target joints, radians, base to wrist 3.
        #[arg(num_args = 6, allow_negative_numbers = true)]
        q: Vec<f64>,
        /// Joint speed, rad/s.
        #[arg(long, default_value_t = 0.5)]
        speed: f64,
        /// Joint acceleration, rad/s².
        #[arg(long, default_value_t = 1.0)]
        accel: f64,
    },
    /// Move the TCP on a straight line to a pose `x y z rx ry rz` (m, rad; base frame).
    MoveL {
        /// Target pose.
        #[arg(num_args = 6, allow_negative_numbers = true)]
        pose: Vec<f64>,
        /// TCP speed, m/s.
        #[arg(long, default_value_t = 0.1)]
        speed: f64,
        /// TCP acceleration, m/s².
        #[arg(long, default_value_t = 0.5)]
        accel: f64,
    },
    /// Stop the running program (the arm decelerates and stops).
    Stop,
    /// Unlock a protective stop (refused within 5 s of it) and close the safety popup.
    UnlockProtectiveStop,
    /// The Robotiq 2F gripper on the robot's URCap socket.
    Gripper {
        /// URCap socket port.
        #[arg(long, default_value_t = 63352)]
        robotiq_port: u16,
        /// Open or close.
        #[command(subcommand)]
        action: GripperAction,
    },
}

/// `pickcell robot gripper` actions.
#[derive(Debug, Subcommand)]
pub enum GripperAction {
    /// Open fully.
    Open,
    /// Close fully, or to a width, with the default or a given force.
    Close {
        /// Target opening, metres.
        #[arg(long)]
        width_m: Option<f64>,
        /// Grip force, newtons.
        #[arg(long)]
        force_n: Option<f64>,
    },
}

impl RobotArgs {
    fn config(&self) -> anyhow::Result<RobotConfig> {
        let mut c = RobotConfig::new(self.host.clone());
        c.rtde_port = self.rtde_port;
        c.dashboard_port = self.dashboard_port;
        c.script_port = self.script_port;
        c.model = self.model.clone();
        c.validate()?;
        Ok(c)
    }
}

const T: Duration = Duration::from_secs(3);

async fn dashboard(c: &RobotConfig) -> anyhow::Result<DashboardClient> {
    DashboardClient::connect(&c.dashboard_addr(), T)
        .await
        .with_context(|| format!("dashboard {}", c.dashboard_addr()))
}

async fn wait_mode(d: &mut DashboardClient, want: RobotMode, limit: Duration) -> anyhow::Result<()> {
    let start = Instant::now();
    loop {
        let mode = d.robot_mode().await?;
        if mode == want {
            return Ok(());
        }
        anyhow::ensure!(
            start.elapsed() < limit,
            "robot mode is {mode:?}, not {want:?}, after {limit:?}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn status(c: &RobotConfig, json: bool) -> anyhow::Result<()> {
    let mut d = dashboard(c).await?;
    let robot_mode = d.robot_mode().await?;
    let safety_mode = d.safety_mode().await?;
    let program = d.program_state().await?;
    let remote = d.is_in_remote_control().await.ok();
    let names: Vec<String> = [
        "timestamp",
        "actual_q",
        "actual_TCP_pose",
        "safety_status_bits",
        "runtime_state",
        "actual_digital_output_bits",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let rtde = RtdeClient::connect(RtdeClientConfig::new(
        format!("{}:{}", c.host, c.rtde_port),
        names,
        vec![],
    ))
    .await
    .context("RTDE")?;
    let data = rtde.latest().context("no RTDE data")?;
    let q = data.vector6d("actual_q").unwrap_or_default();
    let pose = data.vector6d("actual_TCP_pose").unwrap_or_default();
    if json {
        let v = serde_json::json!({
            "robot_mode": format!("{robot_mode:?}"),
            "safety_mode": format!("{safety_mode:?}"),
            "program": { "state": format!("{:?}", program.run), "name": program.name },
            "remote_control": remote,
            "controller_version": rtde.controller_version().to_string(),
            "controller_time_s": data.timestamp(),
            "actual_q_rad": q,
            "actual_tcp_pose": pose,
            "safety_status_bits": data.i64("safety_status_bits"),
            "digital_output_bits": data.i64("actual_digital_output_bits"),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("controller  {} (URControl {})", c.host, rtde.controller_version());
        println!("robot mode  {robot_mode:?}");
        println!(
            "safety      {safety_mode:?} (bits {:#x})",
            data.i64("safety_status_bits").unwrap_or_default()
        );
        println!("program     {:?} {}", program.run, program.name);
        println!(
            "remote      {}",
            remote.map_or("unknown".into(), |r| r.to_string())
        );
        println!("joints rad  {}", q.map(|v| format!("{v:+.4}")).join(" "));
        println!("TCP pose    {}", pose.map(|v| format!("{v:+.4}")).join(" "));
        println!(
            "digital out {:#x}",
            data.i64("actual_digital_output_bits").unwrap_or_default()
        );
    }
    rtde.shutdown().await;
    Ok(())
}

async fn motion(
    c: &RobotConfig,
    safety: &pickcell_ur::safety::SafetyConfig,
    linear: bool,
    target: &[f64],
    params: MotionParams,
) -> anyhow::Result<()> {
    let target: [f64; 6] = target.try_into().context("six values expected")?;
    let kinematics = pickcell_ur::kinematics::UrKinematics::new(
        c.dh().with_context(|| format!("unknown arm model {}", c.model))?,
    )?;
    let arm = RtdeArm::connect(c.arm_config())
        .await
        .context("starting the control program")?;
    // Every motion passes the safety stack: state guard (fresh, RUNNING, NORMAL, latched
    // after a stop), speed caps, joint limits, workspace box.
    let clock = std::sync::Arc::new(arm.state_clock());
    let arm = safety.wrap(arm, kinematics, clock)?;
    let handle = if linear {
        arm.move_l(target, params)?
    } else {
        arm.move_j(target, params)?
    };
    let done = handle.wait().await?;
    println!(
        "done: joints {}",
        done.final_q.map(|v| format!("{v:+.4}")).join(" ")
    );
    println!(
        "      TCP    {}",
        done.final_tcp_pose.map(|v| format!("{v:+.4}")).join(" ")
    );
    Ok(())
}

/// Runs a `pickcell robot` command.
pub async fn run(args: RobotArgs) -> anyhow::Result<()> {
    let c = args.config()?;
    // A bad config stops here, before anything connects or moves.
    let cell = match &args.config {
        Some(path) => crate::config::Config::load(path)?,
        None => crate::config::Config::embedded_default()?,
    };
    let safety = cell.safety;
    match args.command {
        RobotCommand::Status { json } => status(&c, json).await,
        RobotCommand::PowerOn {
            keep_brakes,
            timeout_s,
        } => {
            anyhow::ensure!(
                timeout_s.is_finite() && timeout_s > 0.0,
                "--timeout-s must be positive"
            );
            let limit = Duration::from_secs_f64(timeout_s);
            let mut d = dashboard(&c).await?;
            d.power_on().await?;
            wait_mode(&mut d, RobotMode::Idle, limit).await?;
            if !keep_brakes {
                d.brake_release().await?;
                wait_mode(&mut d, RobotMode::Running, limit).await?;
            }
            println!("robot mode {:?}", d.robot_mode().await?);
            Ok(())
        }
        RobotCommand::PowerOff => {
            dashboard(&c).await?.power_off().await?;
            println!("powering off");
            Ok(())
        }
        RobotCommand::MoveJ { q, speed, accel } => {
            motion(
                &c,
                &safety,
                false,
                &q,
                MotionParams {
                    speed,
                    acceleration: accel,
                    blend_m: 0.0,
                },
            )
            .await
        }
        RobotCommand::MoveL { pose, speed, accel } => {
            motion(
                &c,
                &safety,
                true,
                &pose,
                MotionParams {
                    speed,
                    acceleration: accel,
                    blend_m: 0.0,
                },
            )
            .await
        }
        RobotCommand::Stop => {
            dashboard(&c).await?.stop().await?;
            println!("stopped");
            Ok(())
        }
        RobotCommand::UnlockProtectiveStop => {
            let mut d = dashboard(&c).await?;
            d.unlock_protective_stop().await?;
            d.close_safety_popup().await?;
            println!("protective stop released");
            Ok(())
        }
        RobotCommand::Gripper { robotiq_port, action } => {
            let gripper = RobotiqGripper::connect(RobotiqConfig::new(format!("{}:{robotiq_port}", c.host)))
                .await
                .context("Robotiq gripper")?;
            let handle = match action {
                GripperAction::Open => gripper.open()?,
                GripperAction::Close { width_m, force_n } => {
                    gripper.close(CloseRequest { width_m, force_n })?
                }
            };
            let done = handle.wait().await?;
            println!("{done:?}");
            println!("{:?}", gripper.status()?);
            Ok(())
        }
    }
}

/// [`run`] on a fresh tokio runtime, for a synchronous `main`.
pub fn run_blocking(args: RobotArgs) -> anyhow::Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?
        .block_on(run(args))
}
