//! The Robotiq client against the emulator over real loopback sockets (port 0): activation,
//! open/close, widths, object detection both ways, stop, a bad reply line, a dropped
//! connection, an emergency stop, refused requests; and the emulator's raw protocol.
//!
//! These run on the real clock (the sockets are real); every wait is bounded. Timing
//! tolerances: a motion may not be faster than 60% of stroke/speed (the emulator's model), and
//! not slower than 150% + 1 s (generous, for a loaded machine).

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use pickcell_gripper::robotiq::emulator::{EmulatorConfig, RobotiqEmulator};
use pickcell_gripper::robotiq::{RobotiqConfig, RobotiqGripper, RobotiqModel};
use pickcell_gripper::{CloseRequest, Gripper, GripperError};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

const LIMIT: Duration = Duration::from_secs(10);

fn loopback() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], 0))
}

async fn emulator(config: EmulatorConfig) -> RobotiqEmulator {
    RobotiqEmulator::spawn(loopback(), config)
        .await
        .expect("bind loopback")
}

fn fast_config(addr: SocketAddr) -> RobotiqConfig {
    let mut config = RobotiqConfig::new(addr.to_string());
    config.speed_m_s = 0.150; // full speed: the whole 85 mm stroke in about 0.57 s
    config.poll_period_s = 0.005;
    config
}

fn active() -> EmulatorConfig {
    EmulatorConfig {
        start_active: true,
        ..EmulatorConfig::default()
    }
}

#[tokio::test]
async fn connect_activates_a_reset_gripper() {
    let emu = emulator(EmulatorConfig {
        activation_time: Duration::from_millis(300),
        ..EmulatorConfig::default()
    })
    .await;
    assert_eq!(emu.snapshot().sta, 0);
    let started = Instant::now();
    let gripper = RobotiqGripper::connect(fast_config(emu.local_addr()))
        .await
        .expect("activates");
    let took = started.elapsed();
    assert!(
        took >= Duration::from_millis(300),
        "activation took only {took:?}"
    );
    assert!(took < Duration::from_secs(3), "activation took {took:?}");
    let snap = emu.snapshot();
    assert_eq!((snap.act, snap.sta), (1, 3));
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert!(gripper.status().expect("connected").ready);
}

#[tokio::test]
async fn activation_that_never_finishes_times_out() {
    let emu = emulator(EmulatorConfig {
        activation_time: Duration::from_secs(60),
        ..EmulatorConfig::default()
    })
    .await;
    let mut config = fast_config(emu.local_addr());
    config.activation_timeout_s = 0.3;
    match tokio::time::timeout(LIMIT, RobotiqGripper::connect(config)).await {
        Ok(Err(GripperError::Timeout { after })) => assert_eq!(after, Duration::from_millis(300)),
        other => panic!("expected an activation timeout, got {other:?}"),
    }
}

#[tokio::test]
async fn close_and_open_move_at_the_set_speed() {
    let emu = emulator(active()).await;
    let gripper = RobotiqGripper::connect(fast_config(emu.local_addr()))
        .await
        .expect("connect");
    let started = Instant::now();
    let done = gripper
        .close(CloseRequest::full())
        .expect("sent")
        .wait_timeout(LIMIT)
        .await
        .expect("closes");
    let took = started.elapsed().as_secs_f64();
    // 85 mm at 150 mm/s.
    let expected = 0.085 / 0.150;
    assert!(
        took > 0.6 * expected && took < 1.5 * expected + 1.0,
        "close took {took} s, expected {expected}"
    );
    assert_eq!(done.holding, Some(false));
    assert!(done.width_m.expect("measured") < 1e-3);
    let snap = emu.snapshot();
    assert_eq!((snap.position_count, snap.obj, snap.pre), (255, 3, 255));

    let done = gripper
        .open()
        .expect("sent")
        .wait_timeout(LIMIT)
        .await
        .expect("opens");
    assert!((done.width_m.expect("measured") - 0.085).abs() < 1e-3);
    assert_eq!(emu.snapshot().position_count, 0);
}

#[tokio::test]
async fn slower_speed_takes_longer() {
    let emu = emulator(active()).await;
    let mut config = fast_config(emu.local_addr());
    config.speed_m_s = 0.040;
    let gripper = RobotiqGripper::connect(config).await.expect("connect");
    let started = Instant::now();
    let done = gripper
        .close(CloseRequest::to_width(0.045))
        .expect("sent")
        .wait_timeout(LIMIT)
        .await
        .expect("closes");
    let took = started.elapsed().as_secs_f64();
    let expected = 0.040 / 0.040; // 40 mm of travel at 40 mm/s
    assert!(
        took > 0.6 * expected && took < 1.5 * expected + 1.0,
        "took {took} s, expected {expected}"
    );
    // One count is 85/255 mm.
    assert!(
        (done.width_m.expect("measured") - 0.045).abs() < 0.34e-3,
        "{done:?}"
    );
    assert_eq!(
        emu.snapshot().speed,
        RobotiqModel::TwoF85.speed_to_count(0.040).expect("in range")
    );
}

#[tokio::test]
async fn closing_onto_an_object_detects_it() {
    let emu = emulator(EmulatorConfig {
        inner_object_width_m: Some(0.030),
        start_active: true,
        ..EmulatorConfig::default()
    })
    .await;
    let gripper = RobotiqGripper::connect(fast_config(emu.local_addr()))
        .await
        .expect("connect");
    let done = gripper
        .close(CloseRequest::with_force(50.0))
        .expect("sent")
        .wait_timeout(LIMIT)
        .await
        .expect("closes");
    assert_eq!(done.holding, Some(true));
    assert!(
        (done.width_m.expect("measured") - 0.030).abs() < 0.34e-3,
        "{done:?}"
    );
    let snap = emu.snapshot();
    assert_eq!(snap.obj, 2);
    assert!(snap.holding);
    assert_eq!(
        snap.force,
        RobotiqModel::TwoF85.force_to_count(50.0).expect("in range")
    );
    tokio::time::sleep(Duration::from_millis(50)).await;
    let status = gripper.status().expect("connected");
    assert_eq!(status.holding, Some(true));
    assert!(!status.moving);

    // Closing to a width wider than the object does not touch it.
    gripper
        .open()
        .expect("sent")
        .wait_timeout(LIMIT)
        .await
        .expect("opens");
    let done = gripper
        .close(CloseRequest::to_width(0.050))
        .expect("sent")
        .wait_timeout(LIMIT)
        .await
        .expect("closes");
    assert_eq!(done.holding, Some(false));
    assert_eq!(emu.snapshot().obj, 3);
}

#[tokio::test]
async fn opening_into_an_outer_object_detects_it() {
    let emu = emulator(EmulatorConfig {
        outer_object_width_m: Some(0.060),
        start_active: true,
        ..EmulatorConfig::default()
    })
    .await;
    let gripper = RobotiqGripper::connect(fast_config(emu.local_addr()))
        .await
        .expect("connect");
    gripper
        .close(CloseRequest::full())
        .expect("sent")
        .wait_timeout(LIMIT)
        .await
        .expect("closes");
    let done = gripper
        .open()
        .expect("sent")
        .wait_timeout(LIMIT)
        .await
        .expect("opens");
    assert_eq!(done.holding, Some(true));
    assert!((done.width_m.expect("measured") - 0.060).abs() < 0.34e-3);
    assert_eq!(emu.snapshot().obj, 1);
}

#[tokio::test]
async fn stop_halts_the_fingers_and_resolves_the_handle() {
    let emu = emulator(active()).await;
    let mut config = fast_config(emu.local_addr());
    config.speed_m_s = 0.020;
    let gripper = RobotiqGripper::connect(config).await.expect("connect");
    let handle = gripper.close(CloseRequest::full()).expect("sent");
    tokio::time::sleep(Duration::from_millis(400)).await;
    gripper.stop().expect("stop is accepted");
    match handle.wait_timeout(LIMIT).await {
        Err(GripperError::Stopped) => {}
        other => panic!("expected Stopped, got {other:?}"),
    }
    let at_stop = emu.snapshot().position_count;
    assert!(at_stop > 0 && at_stop < 255, "stopped mid-way, at {at_stop}");
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(
        emu.snapshot().position_count,
        at_stop,
        "fingers stay after a stop"
    );
    assert_eq!(emu.snapshot().gto, 0);
}

#[tokio::test]
async fn a_bad_reply_line_is_a_protocol_error_naming_it() {
    let emu = emulator(active()).await;
    let gripper = RobotiqGripper::connect(fast_config(emu.local_addr()))
        .await
        .expect("connect");
    emu.corrupt_next_reply();
    let outcome = match gripper.close(CloseRequest::full()) {
        Ok(handle) => handle.wait_timeout(LIMIT).await.map(|_| ()),
        Err(e) => Err(e),
    };
    match outcome {
        Err(GripperError::Protocol(text)) => assert!(text.contains("garbled"), "{text}"),
        other => panic!("expected a protocol error, got {other:?}"),
    }
    // The connection is given up: later calls say so, they do not hang or panic.
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert!(matches!(gripper.status(), Err(GripperError::Disconnected { .. })));
    assert!(matches!(gripper.open(), Err(GripperError::Disconnected { .. })));
}

#[tokio::test]
async fn a_dropped_connection_fails_the_motion_and_later_calls() {
    let emu = emulator(active()).await;
    let mut config = fast_config(emu.local_addr());
    config.speed_m_s = 0.020;
    let gripper = RobotiqGripper::connect(config).await.expect("connect");
    let handle = gripper.close(CloseRequest::full()).expect("sent");
    tokio::time::sleep(Duration::from_millis(100)).await;
    emu.drop_connections();
    match handle.wait_timeout(LIMIT).await {
        Err(GripperError::Disconnected { peer, reason }) => {
            assert_eq!(peer, emu.local_addr().to_string());
            assert!(!reason.is_empty());
        }
        other => panic!("expected Disconnected, got {other:?}"),
    }
    assert!(matches!(gripper.status(), Err(GripperError::Disconnected { .. })));
    assert!(matches!(
        gripper.close(CloseRequest::full()),
        Err(GripperError::Disconnected { .. })
    ));
}

#[tokio::test]
async fn connecting_to_nothing_is_disconnected() {
    // Bind and release a port so nothing listens there.
    let listener = std::net::TcpListener::bind(loopback()).expect("bind");
    let addr = listener.local_addr().expect("addr");
    drop(listener);
    match RobotiqGripper::connect(fast_config(addr)).await {
        Err(GripperError::Disconnected { peer, .. }) => assert_eq!(peer, addr.to_string()),
        other => panic!("expected Disconnected, got {other:?}"),
    }
}

#[tokio::test]
async fn emergency_stop_and_faults_fail_the_motion() {
    let emu = emulator(active()).await;
    let gripper = RobotiqGripper::connect(fast_config(emu.local_addr()))
        .await
        .expect("connect");
    emu.set_emergency_stop(true);
    let outcome = gripper
        .close(CloseRequest::full())
        .expect("sent")
        .wait_timeout(LIMIT)
        .await;
    assert!(matches!(outcome, Err(GripperError::Fault(_))), "{outcome:?}");
    let status = gripper.status().expect("still connected");
    assert!(!status.ready && status.fault.is_some(), "{status:?}");
    emu.set_emergency_stop(false);

    emu.inject_fault(0x0E);
    let outcome = gripper
        .close(CloseRequest::full())
        .expect("sent")
        .wait_timeout(LIMIT)
        .await;
    match outcome {
        Err(GripperError::Fault(text)) => assert!(text.contains("14"), "{text}"),
        other => panic!("expected a fault, got {other:?}"),
    }
    assert_eq!(emu.snapshot().position_count, 0, "no motion under a fault");
}

#[tokio::test]
async fn requests_outside_the_model_are_refused_before_sending() {
    let emu = emulator(active()).await;
    let gripper = RobotiqGripper::connect(fast_config(emu.local_addr()))
        .await
        .expect("connect");
    for request in [
        CloseRequest::to_width(0.2),
        CloseRequest::to_width(-0.01),
        CloseRequest::with_force(500.0),
        CloseRequest::with_force(f64::NAN),
    ] {
        assert!(
            matches!(gripper.close(request), Err(GripperError::Refused(_))),
            "{request:?}"
        );
    }
    tokio::time::sleep(Duration::from_millis(50)).await;
    let snap = emu.snapshot();
    assert_eq!(
        (snap.gto, snap.pre, snap.position_count),
        (0, 0, 0),
        "nothing was sent"
    );
}

#[test]
fn config_problems_name_each_key() {
    let mut config = RobotiqConfig::new("");
    config.speed_m_s = 1.0;
    config.force_n = 5.0;
    config.poll_period_s = 0.0;
    config.reply_timeout_s = f64::NAN;
    let keys: Vec<String> = config
        .problems()
        .into_iter()
        .map(|e| match e {
            GripperError::Config { key, .. } => key,
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(
        keys,
        [
            "address",
            "speed_m_s",
            "force_n",
            "reply_timeout_s",
            "poll_period_s"
        ]
    );
    assert!(RobotiqConfig::new("127.0.0.1:63352").problems().is_empty());
}

#[test]
fn unit_conversions_round_trip() {
    for model in [RobotiqModel::TwoF85, RobotiqModel::TwoF140] {
        for count in 0..=255u8 {
            let w = model.count_to_width(count);
            assert_eq!(model.width_to_count(w).expect("in stroke"), count);
        }
        assert_eq!(model.width_to_count(model.stroke_m()).expect("open"), 0);
        assert_eq!(model.width_to_count(0.0).expect("closed"), 255);
        let (lo, hi) = model.force_range_n();
        assert_eq!(model.force_to_count(lo).expect("min"), 0);
        assert_eq!(model.force_to_count(hi).expect("max"), 255);
    }
}

#[tokio::test]
async fn emulator_speaks_the_urcap_protocol() {
    let emu = emulator(EmulatorConfig {
        activation_time: Duration::from_millis(100),
        ..EmulatorConfig::default()
    })
    .await;
    let mut s = TcpStream::connect(emu.local_addr()).await.expect("connect");
    async fn exchange(s: &mut TcpStream, send: &str, expect_len: usize) -> String {
        s.write_all(send.as_bytes()).await.expect("write");
        let mut buf = vec![0u8; expect_len];
        tokio::time::timeout(LIMIT, s.read_exact(&mut buf))
            .await
            .expect("reply in time")
            .expect("read");
        String::from_utf8(buf).expect("ascii")
    }
    assert_eq!(exchange(&mut s, "GET STA\n", 6).await, "STA 0\n");
    assert_eq!(exchange(&mut s, "SET ACT 1\n", 3).await, "ack");
    assert_eq!(exchange(&mut s, "GET STA\n", 6).await, "STA 1\n");
    tokio::time::sleep(Duration::from_millis(150)).await;
    assert_eq!(exchange(&mut s, "GET STA\n", 6).await, "STA 3\n");
    // Several variables in one SET, CRLF tolerated; two GETs in one packet.
    assert_eq!(
        exchange(&mut s, "SET POS 128 SPE 255 FOR 10 GTO 1\r\n", 3).await,
        "ack"
    );
    assert_eq!(
        exchange(&mut s, "GET PRE\nGET OBJ\n", 14).await,
        "PRE 128\nOBJ 0\n"
    );
    // Malformed lines.
    assert_eq!(exchange(&mut s, "HELLO\n", 2).await, "?\n");
    assert_eq!(exchange(&mut s, "SET POS 300\n", 2).await, "?\n");
    assert_eq!(exchange(&mut s, "SET POS\n", 2).await, "?\n");
    assert_eq!(exchange(&mut s, "GET XYZ\n", 6).await, "XYZ ?\n");
    // A line over the limit closes the connection.
    let long = format!("GET {}\n", "A".repeat(2000));
    s.write_all(long.as_bytes()).await.expect("write");
    // The server closes with our unread bytes pending, so the close may arrive as a reset.
    let mut rest = Vec::new();
    let read = tokio::time::timeout(LIMIT, s.read_to_end(&mut rest))
        .await
        .expect("closed in time");
    assert!(read.is_err() || rest == b"?\n", "{read:?} {rest:?}");
}

#[tokio::test]
async fn emulator_state_is_shared_across_connections() {
    let emu = emulator(active()).await;
    let mut first = TcpStream::connect(emu.local_addr()).await.expect("connect");
    first
        .write_all(b"SET POS 255 SPE 255 FOR 0 GTO 1\n")
        .await
        .expect("write");
    let mut ack = [0u8; 3];
    tokio::time::timeout(LIMIT, first.read_exact(&mut ack))
        .await
        .expect("in time")
        .expect("read");
    assert_eq!(&ack, b"ack");
    drop(first);
    // A second client (as after a program restart) sees the same gripper.
    let mut second = TcpStream::connect(emu.local_addr()).await.expect("connect");
    second.write_all(b"GET PRE\n").await.expect("write");
    let mut reply = [0u8; 8];
    tokio::time::timeout(LIMIT, second.read_exact(&mut reply))
        .await
        .expect("in time")
        .expect("read");
    assert_eq!(&reply, b"PRE 255\n");
}

#[tokio::test]
async fn emulator_serves_loopback_only_and_shuts_down() {
    let err = RobotiqEmulator::spawn(SocketAddr::from(([0, 0, 0, 0], 0)), EmulatorConfig::default())
        .await
        .expect_err("not loopback");
    assert_eq!(err.kind(), std::io::ErrorKind::InvalidInput);
    let emu = emulator(active()).await;
    let addr = emu.local_addr();
    let mut s = TcpStream::connect(addr).await.expect("connect");
    tokio::time::timeout(LIMIT, emu.shutdown())
        .await
        .expect("shuts down in time");
    let mut buf = Vec::new();
    let read = tokio::time::timeout(LIMIT, s.read_to_end(&mut buf))
        .await
        .expect("closed in time");
    assert!(matches!(read, Ok(0) | Err(_)), "connection closed by shutdown");
    assert!(TcpStream::connect(addr).await.is_err(), "no longer listening");
}

/// A stand-in URCap that answers from a script, to test the client against replies the
/// emulator never gives. Serves one connection; each received line gets the next reply.
async fn scripted_server(replies: Vec<&'static str>) -> SocketAddr {
    let listener = tokio::net::TcpListener::bind(loopback()).await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(async move {
        let Ok((stream, _)) = listener.accept().await else {
            return;
        };
        let (read, mut write) = stream.into_split();
        let mut lines = tokio::io::AsyncBufReadExt::lines(tokio::io::BufReader::new(read));
        for reply in replies {
            match lines.next_line().await {
                Ok(Some(_)) => {}
                _ => return,
            }
            if write.write_all(reply.as_bytes()).await.is_err() {
                return;
            }
        }
        // Then silence, holding the connection open until the client gives up.
        while let Ok(Some(_)) = lines.next_line().await {}
    });
    addr
}

#[tokio::test]
async fn ack_with_a_newline_and_stray_blank_lines_are_accepted() {
    // GET STA (active), then SET ... GTO 1 answered "ack\n", then polls: STA OBJ POS PRE FLT.
    let addr = scripted_server(vec![
        "STA 3\n",
        "ack\n",
        "STA 3\n",
        "OBJ 3\n",
        "POS 255\n",
        "PRE 255\n",
        "FLT 0\n",
    ])
    .await;
    let gripper = RobotiqGripper::connect(fast_config(addr)).await.expect("connect");
    let done = gripper
        .close(CloseRequest::full())
        .expect("sent")
        .wait_timeout(LIMIT)
        .await
        .expect("closes");
    assert_eq!(done.holding, Some(false));
    assert!(done.width_m.expect("measured") < 1e-3);
}

#[tokio::test]
async fn a_wrong_variable_in_a_reply_is_a_protocol_error() {
    let addr = scripted_server(vec!["POS 3\n"]).await;
    match RobotiqGripper::connect(fast_config(addr)).await {
        Err(GripperError::Protocol(text)) => {
            assert!(text.contains("GET STA") && text.contains("POS 3"), "{text}");
        }
        other => panic!("expected a protocol error, got {other:?}"),
    }
}

#[tokio::test]
async fn a_value_out_of_range_is_a_protocol_error() {
    let addr = scripted_server(vec!["STA 300\n"]).await;
    match RobotiqGripper::connect(fast_config(addr)).await {
        Err(GripperError::Protocol(text)) => assert!(text.contains("300"), "{text}"),
        other => panic!("expected a protocol error, got {other:?}"),
    }
}

#[tokio::test]
async fn a_silent_gripper_times_out() {
    let addr = scripted_server(vec![]).await;
    let mut config = fast_config(addr);
    config.reply_timeout_s = 0.2;
    match tokio::time::timeout(LIMIT, RobotiqGripper::connect(config)).await {
        Ok(Err(GripperError::Timeout { after })) => assert_eq!(after, Duration::from_millis(200)),
        other => panic!("expected a reply timeout, got {other:?}"),
    }
}
