//! Fuzz target: any bytes through the RTDE package reader, both decoders, and the value
//! decoder with a recipe taken from the input; whatever decodes must re-encode to bytes that
//! decode and re-encode to the same bytes (NaN compares unequal, bytes do not).

#![no_main]

use libfuzzer_sys::fuzz_target;
use pickcell_ur::rtde::codec::{self, Direction, Package, PackageReader, ValueType};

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

fuzz_target!(|data: &[u8]| {
    // The first byte picks a recipe of up to 4 types and a chunk size for the reader.
    let Some((&selector, stream)) = data.split_first() else { return };
    let types: Vec<ValueType> = (0..(selector & 3)).map(|i| TYPES[usize::from((selector >> (2 + i)) % 10)]).collect();
    let chunk = usize::from(selector >> 4) + 1;
    let mut reader = PackageReader::new();
    for piece in stream.chunks(chunk) {
        reader.push(piece);
        loop {
            match reader.next_package() {
                Ok(Some(raw)) => {
                    for dir in [Direction::ClientToController, Direction::ControllerToClient] {
                        if let Ok(p) = Package::decode(dir, raw.code, &raw.payload) {
                            // Byte-level idempotence (a NaN frequency is not equal to itself).
                            let again = p.encode().expect("accepted packages re-encode");
                            let back = Package::decode(dir, again[2], &again[3..]).expect("and decode");
                            assert_eq!(back.encode().expect("re-encode"), again);
                        }
                    }
                    if let Ok(values) = codec::decode_values(&types, &raw.payload) {
                        let again = codec::encode_values(&types, &values).expect("values re-encode");
                        let back = codec::decode_values(&types, &again).expect("decode");
                        assert_eq!(codec::encode_values(&types, &back).expect("encode"), again);
                    }
                }
                Ok(None) => break,
                Err(_) => return,
            }
        }
    }
});
