//! Grippers against the simulated controller over loopback: the Robotiq 2F URCap socket the
//! simulator serves, and a valve gripper on the robot's digital outputs through `RtdeArm`.

mod common;

use std::sync::Arc;
use std::time::Duration;

use common::{eventually, running_sim};
use pickcell_gripper::robotiq::{RobotiqConfig, RobotiqGripper};
use pickcell_gripper::{CloseRequest, DigitalIo, Gripper};
use pickcell_ur::control::{RtdeArm, RtdeArmConfig};
use pickcell_ur::io::ArmDigitalIo;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_simulator_serves_a_robotiq_gripper() {
    let sim = running_sim().await;
    let addr = sim.addresses().robotiq.expect("served by default");
    sim.robotiq().expect("emulator").set_inner_object(Some(0.03));
    let gripper = RobotiqGripper::connect(RobotiqConfig::new(addr.to_string()))
        .await
        .expect("activates");
    gripper
        .open()
        .expect("open")
        .wait_timeout(Duration::from_secs(5))
        .await
        .expect("opened");
    let done = gripper
        .close(CloseRequest::full())
        .expect("close")
        .wait_timeout(Duration::from_secs(5))
        .await
        .expect("closed");
    assert_eq!(
        gripper.status().expect("status").holding,
        Some(true),
        "the 3 cm object is held: {done:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn digital_io_through_rtde_arm_switches_the_controller_outputs() {
    let sim = running_sim().await;
    let a = sim.addresses();
    let mut cfg = RtdeArmConfig::new(a.rtde.ip().to_string());
    cfg.rtde_port = a.rtde.port();
    cfg.script_port = a.secondary.port();
    let arm = Arc::new(RtdeArm::connect(cfg).await.expect("arm"));
    let io = ArmDigitalIo::new(arm);
    io.set_digital_out(4, true).expect("set");
    io.set_tool_digital_out(0, true).expect("set tool");
    assert!(
        eventually(Duration::from_secs(2), || sim.state().standard_do == 1 << 4
            && sim.state().tool_do == 1)
        .await
    );
    sim.set_digital_input(2, true);
    assert!(
        eventually(Duration::from_secs(1), || io.digital_in(2).is_ok_and(|v| v)).await,
        "input seen through RTDE"
    );
    sim.set_digital_input(2, false);
    assert!(eventually(Duration::from_secs(1), || io.digital_in(2).is_ok_and(|v| !v)).await);
}
