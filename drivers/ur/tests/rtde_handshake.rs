//! The byte-exact RTDE handshakes of ur-protocols.md §1.5/1.6, against the simulator over a
//! real loopback socket, and the semantics a standard client relies on.

mod common;

use common::{Raw, hex, running_sim};
use pickcell_ur::rtde::codec::{Package, RecipeSlot, ValueType};

/// ur_rtde's default receive recipe on 5.11 (58 names).
fn ur_rtde_receive_recipe() -> Vec<String> {
    let mut names: Vec<String> =
        "timestamp,target_q,target_qd,target_qdd,target_current,target_moment,actual_q,\
        actual_qd,actual_current,joint_control_output,actual_TCP_pose,actual_TCP_speed,actual_TCP_force,\
        target_TCP_pose,target_TCP_speed,actual_digital_input_bits,joint_temperatures,actual_execution_time,\
        robot_mode,joint_mode,safety_mode,actual_tool_accelerometer,speed_scaling,target_speed_fraction,\
        actual_momentum,actual_main_voltage,actual_robot_voltage,actual_robot_current,actual_joint_voltage,\
        actual_digital_output_bits,runtime_state,standard_analog_input0,standard_analog_input1,\
        standard_analog_output0,standard_analog_output1,robot_status_bits,safety_status_bits,ft_raw_wrench,\
        payload,payload_cog,payload_inertia,output_int_register_2"
            .split(',')
            .map(|s| s.trim().to_string())
            .collect();
    names.extend((12..20).map(|i| format!("output_int_register_{i}")));
    names.extend((12..20).map(|i| format!("output_double_register_{i}")));
    names
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ur_rtde_receive_handshake_is_byte_exact() {
    let sim = running_sim().await;
    let mut raw = Raw::connect(sim.addresses().rtde).await;
    raw.send(&hex("00 05 56 00 02")).await;
    assert_eq!(raw.next_bytes().await, hex("00 04 56 01"));
    raw.send(&hex("00 03 76")).await;
    assert_eq!(
        raw.next_bytes().await,
        hex("00 13 76 00000005 0000000b 00000001 0001a71e")
    );
    raw.send(&hex("00 03 76")).await;
    assert_eq!(raw.next_bytes().await.len(), 0x13);

    let names = ur_rtde_receive_recipe();
    assert_eq!(names.len(), 58);
    // ur_rtde's own bytes: frequency 500.0 and the names with a trailing comma.
    let mut request = hex("04 5c 4f 40 7f 40 00 00 00 00 00");
    request.extend_from_slice(format!("{},", names.join(",")).as_bytes());
    assert_eq!(request.len(), 0x045c, "the captured request size");
    raw.send(&request).await;
    let reply = raw.next_bytes().await;
    assert_eq!(
        &reply[..4],
        &hex("01 bc 4f 01")[..],
        "captured reply header: size 444, id 1"
    );
    let types = std::str::from_utf8(&reply[4..]).expect("ascii");
    assert_eq!(
        types.split(',').count(),
        58,
        "one type per real name, none for the trailing comma"
    );
    assert!(types.starts_with("DOUBLE,VECTOR6D,"));
    assert!(types.ends_with(",DOUBLE"));

    raw.send(&hex("00 03 53")).await;
    assert_eq!(raw.next_bytes().await, hex("00 04 53 01"));
    for _ in 0..3 {
        let data = raw.next_bytes().await;
        assert_eq!(
            &data[..4],
            &hex("04 9c 55 01")[..],
            "1180-byte data packages, recipe 1"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn official_client_form_without_trailing_comma_and_types_in_order() {
    let sim = running_sim().await;
    let mut raw = Raw::connect(sim.addresses().rtde).await;
    raw.send(
        &Package::RequestProtocolVersion { version: 2 }
            .encode()
            .expect("encode"),
    )
    .await;
    assert_eq!(raw.next().await, Package::ProtocolVersionReply { accepted: true });
    let names = [
        "timestamp",
        "actual_q",
        "robot_mode",
        "actual_tool_accelerometer",
        "runtime_state",
        "actual_digital_output_bits",
    ];
    let req = Package::SetupOutputs {
        frequency_hz: 125.0,
        names: names.iter().map(|s| s.to_string()).collect(),
    };
    raw.send(&req.encode().expect("encode")).await;
    let types = vec![
        RecipeSlot::Type(ValueType::Double),
        RecipeSlot::Type(ValueType::Vector6d),
        RecipeSlot::Type(ValueType::Int32),
        RecipeSlot::Type(ValueType::Vector3d),
        RecipeSlot::Type(ValueType::Uint32),
        RecipeSlot::Type(ValueType::Uint64),
    ];
    assert_eq!(
        raw.next().await,
        Package::SetupOutputsReply { recipe_id: 1, types }
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn protocol_version_1_and_3_are_refused() {
    let sim = running_sim().await;
    let mut raw = Raw::connect(sim.addresses().rtde).await;
    raw.send(&hex("00 05 56 00 03")).await;
    assert_eq!(raw.next_bytes().await, hex("00 04 56 00"));
    raw.send(&hex("00 05 56 00 01")).await;
    assert_eq!(raw.next_bytes().await, hex("00 04 56 00"));
    raw.send(&hex("00 05 56 00 02")).await;
    assert_eq!(raw.next_bytes().await, hex("00 04 56 01"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pause_is_answered_in_any_state_and_stops_the_stream() {
    let sim = running_sim().await;
    let mut raw = Raw::connect(sim.addresses().rtde).await;
    // RTDEIOInterface's disconnect: P without ever having sent S.
    raw.send(&hex("00 03 50")).await;
    assert_eq!(raw.next_bytes().await, hex("00 04 50 01"));
    let req = Package::SetupOutputs {
        frequency_hz: 500.0,
        names: vec!["timestamp".into()],
    };
    raw.send(&req.encode().expect("encode")).await;
    let _ = raw.next().await;
    raw.send(&hex("00 03 53")).await;
    assert_eq!(raw.next_bytes().await, hex("00 04 53 01"));
    assert!(matches!(raw.next().await, Package::Data { recipe_id: 1, .. }));
    raw.send(&hex("00 03 50")).await;
    // Skip data queued before the P reply, as the official client does.
    loop {
        match raw.next().await {
            Package::Data { .. } => continue,
            other => {
                assert_eq!(other, Package::PauseReply { accepted: true });
                break;
            }
        }
    }
    let mut buf = [0u8; 64];
    let quiet = tokio::time::timeout(std::time::Duration::from_millis(100), async {
        use tokio::io::AsyncReadExt;
        raw.stream.read(&mut buf).await
    })
    .await;
    assert!(quiet.is_err(), "no data after the pause");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn input_recipes_count_from_one_and_apply_before_start() {
    let sim = running_sim().await;
    let mut raw = Raw::connect(sim.addresses().rtde).await;
    // RTDEIOInterface: V, then input recipes, never O or S.
    raw.send(&hex("00 05 56 00 02")).await;
    let _ = raw.next_bytes().await;
    for (i, names) in [
        "input_int_register_23",
        "input_int_register_23,standard_digital_output_mask,standard_digital_output",
    ]
    .iter()
    .enumerate()
    {
        let mut pkg = ((names.len() + 3) as u16).to_be_bytes().to_vec();
        pkg.push(b'I');
        pkg.extend_from_slice(names.as_bytes());
        raw.send(&pkg).await;
        match raw.next().await {
            Package::SetupInputsReply { recipe_id, .. } => assert_eq!(usize::from(recipe_id), i + 1),
            other => panic!("expected an input setup reply, got {other:?}"),
        }
    }
    // The captured setStandardDigitalOut(1, true) package.
    raw.send(&hex("00 0a 55 02 0000000d 02 02")).await;
    assert!(
        common::eventually(std::time::Duration::from_secs(1), || {
            let s = sim.state();
            s.standard_do == 2 && s.in_int[23] == 13
        })
        .await,
        "the input package was applied"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn not_found_and_in_use_fill_their_slots() {
    let sim = running_sim().await;
    sim.set_in_use(&["input_int_register_3"]);
    let mut raw = Raw::connect(sim.addresses().rtde).await;
    let req = Package::SetupOutputs {
        frequency_hz: 500.0,
        names: vec!["timestamp".into(), "bogus_field".into()],
    };
    raw.send(&req.encode().expect("encode")).await;
    match raw.next().await {
        Package::SetupOutputsReply { types, .. } => {
            assert_eq!(
                types,
                vec![RecipeSlot::Type(ValueType::Double), RecipeSlot::NotFound]
            );
        }
        other => panic!("{other:?}"),
    }
    let req = Package::SetupInputs {
        names: vec!["input_int_register_2".into(), "input_int_register_3".into()],
    };
    raw.send(&req.encode().expect("encode")).await;
    assert_eq!(
        raw.next().await,
        Package::SetupInputsReply {
            recipe_id: 0,
            types: vec![RecipeSlot::Type(ValueType::Int32), RecipeSlot::InUse]
        }
    );
    // An input field owned by one connection is IN_USE for another, and free once it closes.
    let mut owner = Raw::connect(sim.addresses().rtde).await;
    owner
        .send(
            &Package::SetupInputs {
                names: vec!["speed_slider_mask".into()],
            }
            .encode()
            .expect("e"),
        )
        .await;
    assert!(matches!(
        owner.next().await,
        Package::SetupInputsReply { recipe_id: 1, .. }
    ));
    raw.send(
        &Package::SetupInputs {
            names: vec!["speed_slider_mask".into()],
        }
        .encode()
        .expect("e"),
    )
    .await;
    assert!(matches!(
        raw.next().await,
        Package::SetupInputsReply { recipe_id: 0, .. }
    ));
    drop(owner);
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    raw.send(
        &Package::SetupInputs {
            names: vec!["speed_slider_mask".into()],
        }
        .encode()
        .expect("e"),
    )
    .await;
    assert!(matches!(
        raw.next().await,
        Package::SetupInputsReply { recipe_id: 1, .. }
    ));
}
