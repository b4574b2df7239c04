//! The RTDE client against the simulator and against misbehaving servers: rates, the field
//! errors, reconnect after a dropped connection, stale-stream detection, malformed packages.

mod common;

use std::time::Duration;

use common::{eventually, running_sim, sim_with};
use pickcell_ur::error::UrError;
use pickcell_ur::rtde::codec::PackageType;
use pickcell_ur::rtde::codec::frame;
use pickcell_ur::rtde::{ControllerVersion, LinkStatus, RtdeClient, RtdeClientConfig, Value};
use pickcell_ur::sim::SimConfig;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;

fn names(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_at_500_hz_on_e_series_with_consecutive_timestamps() {
    let sim = running_sim().await;
    let mut cfg = RtdeClientConfig::new(
        sim.addresses().rtde.to_string(),
        names(&["timestamp", "actual_q"]),
        vec![],
    );
    cfg.stale_periods = 1000; // this test is about timestamps, not a loaded machine's gaps
    let client = RtdeClient::connect(cfg).await.expect("connects");
    assert_eq!(client.frequency_hz(), 500.0);
    assert_eq!(
        client.controller_version(),
        ControllerVersion {
            major: 5,
            minor: 11,
            bugfix: 1,
            build: 108_318
        }
    );
    let mut rx = client.subscribe();
    let mut stamps = Vec::new();
    while stamps.len() < 50 {
        tokio::time::timeout(Duration::from_secs(1), rx.changed())
            .await
            .expect("data")
            .expect("open");
        if let Some(d) = rx.borrow_and_update().clone() {
            stamps.push(d.timestamp().expect("timestamp"));
        }
    }
    let steps: Vec<f64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
    // Newest wins, so a slow reader may skip; every step is a whole number of 2 ms periods.
    for s in &steps {
        let periods = s / 0.002;
        assert!(
            (periods - periods.round()).abs() < 1e-6 && periods.round() >= 1.0,
            "step {s}"
        );
    }
    assert_eq!(client.stats().reconnects, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cb3_controller_gives_125_hz() {
    let mut cfg = SimConfig::default().running();
    cfg.version = ControllerVersion {
        major: 3,
        minor: 15,
        bugfix: 7,
        build: 1,
    };
    let sim = sim_with(cfg).await;
    let client = RtdeClient::connect(RtdeClientConfig::new(
        sim.addresses().rtde.to_string(),
        names(&["timestamp"]),
        vec![],
    ))
    .await
    .expect("connects");
    assert_eq!(client.frequency_hz(), 125.0);
    let t0 = client.latest().and_then(|d| d.timestamp()).expect("first");
    tokio::time::sleep(Duration::from_millis(200)).await;
    let t1 = client.latest().and_then(|d| d.timestamp()).expect("later");
    let periods = (t1 - t0) / 0.008;
    assert!(
        (periods - periods.round()).abs() < 1e-6,
        "125 Hz timestamps step by 8 ms: {t0} → {t1}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_output_field_is_an_error_naming_it() {
    let sim = running_sim().await;
    let cfg = RtdeClientConfig::new(
        sim.addresses().rtde.to_string(),
        names(&["timestamp", "bogus_field", "actual_q"]),
        vec![],
    );
    match RtdeClient::connect(cfg).await {
        Err(UrError::FieldNotFound { names, .. }) => assert_eq!(names, vec!["bogus_field".to_string()]),
        other => panic!("expected FieldNotFound, got {other:?}"),
    }
    // An output name used as an input is not found either.
    let cfg = RtdeClientConfig::new(
        sim.addresses().rtde.to_string(),
        vec![],
        vec![names(&["actual_q"])],
    );
    let err = RtdeClient::connect(cfg).await.expect_err("not writable");
    assert!(err.to_string().contains("actual_q"), "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn field_in_use_is_an_error_naming_it() {
    let sim = running_sim().await;
    sim.set_in_use(&["input_int_register_0", "speed_slider_mask"]);
    let cfg = RtdeClientConfig::new(
        sim.addresses().rtde.to_string(),
        names(&["timestamp"]),
        vec![
            names(&["input_int_register_24"]),
            names(&[
                "input_int_register_0",
                "speed_slider_mask",
                "input_int_register_1",
            ]),
        ],
    );
    match RtdeClient::connect(cfg).await {
        Err(e @ UrError::FieldInUse { .. }) => {
            let UrError::FieldInUse { names, .. } = &e else {
                unreachable!()
            };
            assert_eq!(
                names,
                &vec![
                    "input_int_register_0".to_string(),
                    "speed_slider_mask".to_string()
                ]
            );
            assert!(e.to_string().contains("upper register range"), "{e}");
        }
        other => panic!("expected FieldInUse, got {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn inputs_reach_the_controller() {
    let sim = running_sim().await;
    let cfg = RtdeClientConfig::new(
        sim.addresses().rtde.to_string(),
        names(&["timestamp", "input_int_register_30", "input_double_register_31"]),
        vec![names(&["input_int_register_30", "input_double_register_31"])],
    );
    let client = RtdeClient::connect(cfg).await.expect("connects");
    client
        .send_inputs(0, vec![Value::Int32(-77), Value::Double(2.5)])
        .expect("queued");
    assert!(
        eventually(Duration::from_secs(1), || {
            client.latest().is_some_and(|d| {
                d.i64("input_int_register_30") == Some(-77) && d.f64("input_double_register_31") == Some(2.5)
            })
        })
        .await
    );
    // Wrong types and counts are refused before anything is sent.
    assert!(matches!(
        client.send_inputs(0, vec![Value::Double(1.0), Value::Double(2.5)]),
        Err(UrError::BadValue { .. })
    ));
    assert!(matches!(
        client.send_inputs(0, vec![Value::Int32(1)]),
        Err(UrError::BadValue { .. })
    ));
    assert!(matches!(
        client.send_inputs(3, vec![]),
        Err(UrError::BadValue { .. })
    ));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reconnects_after_the_controller_drops_the_connection() {
    let sim = running_sim().await;
    let mut cfg = RtdeClientConfig::new(
        sim.addresses().rtde.to_string(),
        names(&["timestamp", "input_int_register_40"]),
        vec![names(&["input_int_register_40"])],
    );
    cfg.backoff_initial = Duration::from_millis(20);
    let client = RtdeClient::connect(cfg).await.expect("connects");
    client.send_inputs(0, vec![Value::Int32(5)]).expect("queued");
    assert!(eventually(Duration::from_secs(1), || sim.state().in_int[40] == 5).await);
    let mut status = client.status_watch();
    sim.drop_connections();
    tokio::time::timeout(
        Duration::from_secs(1),
        status.wait_for(|s| matches!(s, LinkStatus::Reconnecting { .. })),
    )
    .await
    .expect("noticed the drop")
    .expect("open");
    // The register is cleared by someone else while we are away; the client re-sends its last inputs.
    sim.with_state(|s| s.in_int[40] = 0);
    tokio::time::timeout(
        Duration::from_secs(2),
        status.wait_for(|s| *s == LinkStatus::Connected),
    )
    .await
    .expect("reconnected")
    .expect("open");
    assert_eq!(client.stats().reconnects, 1);
    assert!(
        eventually(Duration::from_secs(1), || sim.state().in_int[40] == 5).await,
        "last inputs re-sent"
    );
    let before = client.stats().received;
    assert!(
        eventually(Duration::from_secs(1), || client.stats().received > before + 10).await,
        "data flows again"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_stream_recovers_and_the_old_connection_releases_its_inputs_first() {
    let sim = running_sim().await;
    // With an input recipe: the reconnect must release its fields before claiming them again.
    let mut cfg = RtdeClientConfig::new(
        sim.addresses().rtde.to_string(),
        names(&["timestamp"]),
        vec![names(&["input_int_register_44"])],
    );
    cfg.stale_periods = 25; // 50 ms at 500 Hz
    cfg.backoff_initial = Duration::from_millis(10);
    let client = RtdeClient::connect(cfg).await.expect("connects");
    sim.stall_stream(Duration::from_millis(300));
    assert!(
        eventually(Duration::from_secs(1), || client.stats().stale_events >= 1).await,
        "stall noticed"
    );
    assert!(
        eventually(Duration::from_secs(3), || client.status()
            == LinkStatus::Connected
            && client.stats().reconnects >= 1)
        .await,
        "recovered: {:?} {:?}",
        client.status(),
        client.stats()
    );
}

/// A server that does the handshake right up to the output setup and then sends `tail`.
async fn bad_server(tail: Vec<u8>) -> std::net::SocketAddr {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(async move {
        let Ok((mut s, _)) = listener.accept().await else {
            return;
        };
        let mut buf = [0u8; 4096];
        // V
        let _ = s.read(&mut buf).await;
        let _ = s.write_all(&[0, 4, b'V', 1]).await;
        // v
        let _ = s.read(&mut buf).await;
        let mut v = vec![0, 19, b'v'];
        for x in [5u32, 11, 1, 1] {
            v.extend_from_slice(&x.to_be_bytes());
        }
        let _ = s.write_all(&v).await;
        // O
        let _ = s.read(&mut buf).await;
        let _ = s
            .write_all(&frame(PackageType::SetupOutputs, b"\x01DOUBLE").expect("frame"))
            .await;
        // S
        let _ = s.read(&mut buf).await;
        let _ = s.write_all(&[0, 4, b'S', 1]).await;
        let _ = s.write_all(&tail).await;
        tokio::time::sleep(Duration::from_secs(2)).await;
    });
    addr
}

async fn first_error(tail: Vec<u8>) -> UrError {
    let addr = bad_server(tail).await;
    let mut cfg = RtdeClientConfig::new(addr.to_string(), names(&["timestamp"]), vec![]);
    cfg.reply_timeout = Duration::from_millis(500);
    RtdeClient::connect(cfg)
        .await
        .expect_err("the bad package is an error")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_packages_are_clear_errors() {
    // A data package one byte short of the recipe.
    let e = first_error(frame(PackageType::DataPackage, &[1, 0, 0, 0, 0, 0, 0, 0]).expect("f")).await;
    assert!(
        matches!(e, UrError::Codec { .. }) && e.to_string().contains("'U'"),
        "{e}"
    );
    // A data package for another recipe.
    let mut other = vec![7u8];
    other.extend_from_slice(&1.0f64.to_be_bytes());
    let e = first_error(frame(PackageType::DataPackage, &other).expect("f")).await;
    assert!(e.to_string().contains("recipe 7"), "{e}");
    // A size below the header.
    let e = first_error(vec![0, 1, b'U']).await;
    assert!(e.to_string().contains("size 1"), "{e}");
    // An unknown package type.
    let e = first_error(vec![0, 3, b'Z']).await;
    assert!(e.to_string().contains("0x5a"), "{e}");
    // A text message whose length runs past the package.
    let e = first_error(frame(PackageType::TextMessage, &[200, b'h', b'i']).expect("f")).await;
    assert!(e.to_string().contains("'M'"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_server_times_out_naming_the_request() {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    let _keep = tokio::spawn(async move {
        let accepted = listener.accept().await;
        tokio::time::sleep(Duration::from_secs(3)).await;
        drop(accepted);
    });
    let mut cfg = RtdeClientConfig::new(addr.to_string(), names(&["timestamp"]), vec![]);
    cfg.reply_timeout = Duration::from_millis(200);
    let e = RtdeClient::connect(cfg).await.expect_err("times out");
    assert!(
        matches!(e, UrError::Timeout { .. }) && e.to_string().contains("protocol version"),
        "{e}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn text_messages_reach_subscribers_and_do_not_break_the_stream() {
    // A server that streams `timestamp` and, a little after the start, sends a text message.
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(async move {
        let Ok((mut s, _)) = listener.accept().await else {
            return;
        };
        let mut buf = [0u8; 4096];
        let _ = s.read(&mut buf).await;
        let _ = s.write_all(&[0, 4, b'V', 1]).await;
        let _ = s.read(&mut buf).await;
        let mut v = vec![0, 19, b'v'];
        for x in [5u32, 11, 1, 1] {
            v.extend_from_slice(&x.to_be_bytes());
        }
        let _ = s.write_all(&v).await;
        let _ = s.read(&mut buf).await;
        let _ = s
            .write_all(&frame(PackageType::SetupOutputs, b"\x01DOUBLE").expect("frame"))
            .await;
        let _ = s.read(&mut buf).await;
        let _ = s.write_all(&[0, 4, b'S', 1]).await;
        for i in 0..100u32 {
            let mut payload = vec![1u8];
            payload.extend_from_slice(&(f64::from(i) * 0.002).to_be_bytes());
            if s.write_all(&frame(PackageType::DataPackage, &payload).expect("f"))
                .await
                .is_err()
            {
                return;
            }
            if i == 30 {
                let text = pickcell_ur::rtde::codec::Package::TextMessage {
                    message: "SafetySetup has not been confirmed yet".into(),
                    source: "Controller".into(),
                    level: pickcell_ur::rtde::codec::MessageLevel::Warning,
                };
                let _ = s.write_all(&text.encode().expect("encode")).await;
            }
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    });
    let mut cfg = RtdeClientConfig::new(addr.to_string(), names(&["timestamp"]), vec![]);
    cfg.stale_periods = 500; // this fake serves one connection: do not let jitter make it reconnect
    let client = RtdeClient::connect(cfg).await.expect("connects");
    let mut texts = client.texts();
    let t = tokio::time::timeout(Duration::from_secs(2), texts.recv())
        .await
        .expect("a text")
        .expect("open");
    assert_eq!(t.message, "SafetySetup has not been confirmed yet");
    assert_eq!(t.source, "Controller");
    assert!(eventually(Duration::from_secs(1), || client.stats().received > 40).await);
    assert_eq!(client.stats().text_messages, 1);
    assert_eq!(
        client.stats().reconnects,
        0,
        "the message did not break the stream"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reconnect_backoff_doubles_up_to_its_cap() {
    let sim = running_sim().await;
    let mut cfg = RtdeClientConfig::new(sim.addresses().rtde.to_string(), names(&["timestamp"]), vec![]);
    cfg.backoff_initial = Duration::from_millis(10);
    cfg.backoff_max = Duration::from_millis(40);
    let client = RtdeClient::connect(cfg).await.expect("connects");
    sim.shutdown().await; // the controller is gone for good: every attempt is refused
    let mut status = client.status_watch();
    let start = std::time::Instant::now();
    tokio::time::timeout(
        Duration::from_secs(1),
        status.wait_for(|s| matches!(s, LinkStatus::Reconnecting { .. })),
    )
    .await
    .expect("noticed")
    .expect("open");
    tokio::time::sleep(Duration::from_millis(600)).await;
    let LinkStatus::Reconnecting { attempt, last_error } = client.status() else {
        panic!("{:?}", client.status())
    };
    let elapsed = start.elapsed().as_secs_f64();
    // Capped at 40 ms: about 10 + 20 + 40 n ms for n attempts, so 600 ms gives more than 9;
    // uncapped doubling would give 6. Never faster than the cap allows either.
    assert!(attempt >= 9, "{attempt} attempts in {elapsed:.2} s");
    assert!(
        f64::from(attempt) <= 3.0 + elapsed / 0.04,
        "{attempt} attempts in {elapsed:.2} s"
    );
    assert!(last_error.contains("connect"), "{last_error}");
}
