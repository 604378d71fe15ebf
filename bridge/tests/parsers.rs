//! Property tests of the message and frame parsers: arbitrary input never panics, and every
//! frame and message survives its own encoding.

use proptest::prelude::*;
use scr_bridge::protocol::{ClientMessage, Role, decode_client, encode_client};
use scr_bridge::serial::frame::{Frame, LineReader, decode, encode};

fn frame() -> impl Strategy<Value = Frame> {
    prop_oneof![
        any::<u32>().prop_map(|protocol| Frame::Hello { protocol }),
        ("[A-Za-z0-9._-]{1,12}", 1usize..16, any::<u32>()).prop_map(|(version, channels, max_mbar)| Frame::Firmware {
            version,
            channels,
            max_mbar
        }),
        (any::<u32>(), proptest::collection::vec(0u32..10000, 1..8))
            .prop_map(|(seq, mbar)| Frame::Setpoint { seq, mbar }),
        (
            any::<u32>(),
            any::<u64>(),
            proptest::collection::vec(-500i32..10000, 1..8)
        )
            .prop_map(|(seq, t_ms, mbar)| Frame::Measurement { seq, t_ms, mbar }),
        any::<u32>().prop_map(|seq| Frame::Vent { seq }),
        any::<u32>().prop_map(|seq| Frame::Ping { seq }),
        any::<u32>().prop_map(|seq| Frame::Ack { seq }),
        (any::<u32>(), "[A-Za-z0-9 ._-]{0,30}").prop_map(|(code, text)| Frame::Error { code, text }),
    ]
}

proptest! {
    #[test]
    fn frames_round_trip(f in frame()) {
        let line = encode(&f);
        prop_assert!(line.len() <= scr_bridge::serial::frame::MAX_LINE + 1);
        prop_assert_eq!(decode(line.as_bytes()), Ok(f));
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let _ = decode(&bytes);
        let mut r = LineReader::new();
        let _ = r.push(&bytes);
    }

    #[test]
    fn a_flipped_byte_is_caught(f in frame(), pos in any::<prop::sample::Index>(), bit in 0u8..7) {
        let mut line = encode(&f).into_bytes();
        let n = line.len() - 1; // keep the newline
        let i = pos.index(n);
        line[i] ^= 1 << bit;
        // Either a clean error or (if the flip hit the checksum's case) the same frame.
        if let Ok(g) = decode(&line) { prop_assert_eq!(g, f); }
    }

    #[test]
    fn arbitrary_text_never_panics(s in ".{0,300}") {
        let _ = decode_client(&s);
        let _ = decode_client(&format!("{{\"v\":1,\"type\":{s}}}"));
    }

    #[test]
    fn plans_round_trip(rows in proptest::collection::vec(proptest::collection::vec(0.0f64..1.0, 4), 0..50), id in "[a-z0-9]{1,8}") {
        let m = ClientMessage::UploadPlan { plan_id: id, dt: 0.02, pressures: rows, scoring: None };
        prop_assert_eq!(decode_client(&encode_client(&m)).unwrap(), m);
        let h = ClientMessage::Hello { token: "t".into(), role: Role::Observe };
        prop_assert_eq!(decode_client(&encode_client(&h)).unwrap(), h);
    }
}
