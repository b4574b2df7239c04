//! The RTDE parser under random and mutated input, seeded and bounded (the stable companion of
//! the cargo-fuzz target in `drivers/ur/fuzz`): it never panics, and whatever it accepts
//! re-encodes to a package that decodes to the same value. The simulator's RTDE server, fed
//! random bytes, keeps serving other clients.

use std::time::Duration;

use pickcell_ur::rtde::codec::{
    self, Direction, MessageLevel, Package, PackageReader, RecipeSlot, Value, ValueType,
};
use pickcell_ur::rtde::{RtdeClient, RtdeClientConfig};
use pickcell_ur::sim::{SimConfig, SimController};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::io::AsyncWriteExt;

const TYPES: [ValueType; 10] = [
    ValueType::Bool,
    ValueType::Uint8,
    ValueType::Uint32,
    ValueType::Uint64,
    ValueType::Int32,
    ValueType::Double,
    ValueType::Vector3d,
    ValueType::Vector6d,
    ValueType::Vector6Int32,
    ValueType::Vector6Uint32,
];

fn samples() -> Vec<Vec<u8>> {
    let pkgs = vec![
        Package::RequestProtocolVersion { version: 2 },
        Package::ProtocolVersionReply { accepted: true },
        Package::GetUrcontrolVersion,
        Package::UrcontrolVersion {
            major: 5,
            minor: 11,
            bugfix: 1,
            build: 108_318,
        },
        Package::TextMessage {
            message: "hello".into(),
            source: "pickcell".into(),
            level: MessageLevel::Warning,
        },
        Package::SetupOutputs {
            frequency_hz: 500.0,
            names: vec!["timestamp".into(), "actual_q".into()],
        },
        Package::SetupOutputsReply {
            recipe_id: 1,
            types: vec![RecipeSlot::Type(ValueType::Double), RecipeSlot::NotFound],
        },
        Package::SetupInputs {
            names: vec!["input_int_register_24".into()],
        },
        Package::SetupInputsReply {
            recipe_id: 0,
            types: vec![RecipeSlot::InUse],
        },
        Package::Start,
        Package::StartReply { accepted: true },
        Package::Pause,
        Package::PauseReply { accepted: false },
        Package::Data {
            recipe_id: 1,
            values: vec![0x40, 0, 0, 0, 0, 0, 0, 0],
        },
    ];
    pkgs.iter().map(|p| p.encode().expect("samples encode")).collect()
}

/// Feeds `bytes` to a reader in random chunks and checks every package it yields.
fn exercise(rng: &mut ChaCha8Rng, bytes: &[u8]) -> usize {
    let mut reader = PackageReader::new();
    let mut accepted = 0;
    let mut rest = bytes;
    while !rest.is_empty() {
        let n = rng.random_range(1..=rest.len());
        reader.push(&rest[..n]);
        rest = &rest[n..];
        loop {
            match reader.next_package() {
                Ok(Some(raw)) => {
                    for dir in [Direction::ClientToController, Direction::ControllerToClient] {
                        if let Ok(p) = Package::decode(dir, raw.code, &raw.payload) {
                            accepted += 1;
                            // Byte-level idempotence (a NaN frequency is not equal to itself).
                            let again = p.encode().expect("an accepted package re-encodes");
                            let back = Package::decode(dir, again[2], &again[3..]).expect("and decodes");
                            assert_eq!(back.encode().expect("re-encodes"), again, "round trip of {p:?}");
                        }
                    }
                    let types: Vec<ValueType> = (0..rng.random_range(0..6))
                        .map(|_| TYPES[rng.random_range(0..10)])
                        .collect();
                    if let Ok(values) = codec::decode_values(&types, &raw.payload) {
                        let again = codec::encode_values(&types, &values).expect("values re-encode");
                        // Bools other than 0/1 normalise once; then the bytes are stable.
                        let back = codec::decode_values(&types, &again).expect("decode");
                        assert_eq!(codec::encode_values(&types, &back).expect("encode"), again);
                    }
                }
                Ok(None) => break,
                Err(_) => return accepted, // unframeable: a real client drops the connection here
            }
        }
    }
    accepted
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0001);
    let mut accepted = 0;
    for _ in 0..20_000 {
        let len = rng.random_range(0..200);
        let mut bytes: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        // Plausible headers now and then, so the decoders see payloads, not only framing errors.
        if len >= 3 && rng.random_bool(0.7) {
            let size = rng.random_range(3..=len.min(120)) as u16;
            bytes[..2].copy_from_slice(&size.to_be_bytes());
            bytes[2] = *b"VvMUOISP".get(rng.random_range(0..8)).expect("index");
        }
        accepted += exercise(&mut rng, &bytes);
    }
    assert!(
        accepted > 1000,
        "only {accepted} packages decoded: the generator is not reaching the decoders"
    );
}

#[test]
fn mutated_valid_packages_never_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0002);
    let samples = samples();
    for _ in 0..20_000 {
        let mut bytes = samples[rng.random_range(0..samples.len())].clone();
        for _ in 0..rng.random_range(1..4) {
            match rng.random_range(0..4) {
                0 if !bytes.is_empty() => {
                    let i = rng.random_range(0..bytes.len());
                    bytes[i] ^= 1 << rng.random_range(0..8);
                }
                1 => {
                    let i = rng.random_range(0..=bytes.len());
                    bytes.insert(i, rng.random());
                }
                2 if !bytes.is_empty() => {
                    let i = rng.random_range(0..bytes.len());
                    bytes.remove(i);
                }
                _ => bytes.truncate(rng.random_range(0..=bytes.len())),
            }
        }
        exercise(&mut rng, &bytes);
    }
    // And the unmutated samples all come back whole.
    for s in &samples {
        let mut reader = PackageReader::new();
        reader.push(s);
        assert!(reader.next_package().expect("frames").is_some());
    }
}

#[test]
fn wrong_value_types_are_errors_not_bytes() {
    assert!(codec::encode_values(&[ValueType::Int32], &[Value::Double(1.0)]).is_err());
    assert!(codec::encode_values(&[ValueType::Int32, ValueType::Bool], &[Value::Int32(1)]).is_err());
    assert!(codec::decode_values(&[ValueType::Vector6d], &[0; 47]).is_err());
    assert!(codec::decode_values(&[ValueType::Vector6d], &[0; 49]).is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_simulator_survives_random_bytes() {
    let sim = SimController::spawn(SimConfig::default().running())
        .await
        .expect("sim");
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0003);
    for _ in 0..50 {
        let Ok(mut s) = tokio::net::TcpStream::connect(sim.addresses().rtde).await else {
            continue;
        };
        let len = rng.random_range(1..2000);
        let mut bytes: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        if rng.random_bool(0.5) {
            bytes[0] = 0;
            bytes[1] = rng.random_range(3..40);
            bytes[2] = *b"VvMUOISP".get(rng.random_range(0..8)).expect("index");
        }
        // The server may close on us mid-write; that is fine.
        let _ = s.write_all(&bytes).await;
    }
    let cfg = RtdeClientConfig::new(sim.addresses().rtde.to_string(), vec!["timestamp".into()], vec![]);
    let client = tokio::time::timeout(Duration::from_secs(3), RtdeClient::connect(cfg))
        .await
        .expect("in time")
        .expect("the server still serves");
    assert!(client.latest().is_some());
}
