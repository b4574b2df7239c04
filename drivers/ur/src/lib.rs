//! Universal Robots arms for pickcell.
//!
//! - [`arm`]: the [`Arm`](arm::Arm) trait every backend implements, the robot state it reports
//!   and the [`MotionHandle`](arm::MotionHandle) a motion returns.
//! - [`kinematics`]: DH models of the UR family, forward kinematics, the analytic inverse (all
//!   eight solutions, joint limits, TCP offset) and the UR pose-vector conversions.
//! - [`rtde`]: the RTDE codec, connection and long-lived client (port 30004).
//! - [`error`]: [`UrError`](error::UrError), the transports' errors.
//! - [`dashboard`]: the dashboard client (port 29999).
//! - [`control`]: pickcell's URScript control program, its register map and
//!   [`RtdeArm`](control::RtdeArm), the [`Arm`](arm::Arm) over them.
//! - [`sim`]: the simulated controller behind `pickcell-ursim`.
//! - [`config`]: [`RobotConfig`](config::RobotConfig), validated with every problem named.
//! - [`fake`]: [`FakeArm`](fake::FakeArm), recording commands and injecting faults.
//! - [`safety`]: safety rules as [`Arm`](arm::Arm) wrappers (state and stop latch, speed caps,
//!   joint limits, workspace box) and their [`SafetyConfig`](safety::SafetyConfig).
//! - [`io`]: the robot's digital I/O as a gripper's [`DigitalIo`](pickcell_gripper::DigitalIo).
//!
//! Everything reaches a robot over TCP with UR's own protocols (RTDE 30004, dashboard 29999,
//! script port 30002/30003); the simulated controller speaks the same bytes on loopback.

pub mod arm;
pub mod config;
pub mod control;
pub mod dashboard;
pub mod error;
pub mod fake;
pub mod io;
pub mod kinematics;
pub mod rtde;
pub mod safety;
pub mod sim;
