//! Codec tests on top of the unit round trips: byte fixtures captured from a
//! real sumo (`cargo run -p destine-sim --example capture_fixtures`) and
//! random or truncated input, which must never panic the decoder.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use destine_sim::traci::codec::{split_message, Reader, Value, Writer};
use destine_sim::traci::constants as tc;
use destine_sim::traci::{Response, TraciError};
use proptest::prelude::*;

fn fixture(name: &str) -> Vec<u8> {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn body(bytes: &[u8]) -> &[u8] {
    let (body, used) = split_message(bytes).unwrap().expect("a whole message");
    assert_eq!(used, bytes.len());
    body
}

#[test]
fn fixture_get_version() {
    let bytes = fixture("get_version.bin");
    let mut r = Response::from_body(body(&bytes));
    r.status(tc::CMD_GETVERSION, "", 0).unwrap();
    let (id, mut c) = r.command("version").unwrap();
    assert_eq!(id, tc::CMD_GETVERSION);
    assert_eq!(c.i32().unwrap(), tc::TRACI_VERSION);
    assert!(c.string().unwrap().contains("1.28"));
    assert!(r.is_at_end());
}

#[test]
fn fixture_step_with_subscriptions() {
    let bytes = fixture("step_with_subscriptions.bin");
    let mut r = Response::from_body(body(&bytes));
    r.status(tc::CMD_SIMSTEP, "", 0).unwrap();
    let n = r.i32().unwrap();
    assert!(n >= 4, "{n} subscription results");
    let mut vehicles = 0;
    for _ in 0..n {
        let s = r.subscription().unwrap();
        if s.response_id == 0xe4 {
            vehicles += 1;
            assert_eq!(s.vars.len(), 9);
            assert!(matches!(s.vars[0].value, Ok(Value::Position2D { .. })));
        } else {
            assert_eq!(s.response_id, 0xeb);
        }
    }
    assert!(vehicles >= 3);
    assert!(r.is_at_end());
}

#[test]
fn fixture_get_and_error_status() {
    let id = String::from_utf8(fixture("get_speed.id")).unwrap();
    let bytes = fixture("get_speed.bin");
    let mut r = Response::from_body(body(&bytes));
    let v = r
        .get_answer(tc::CMD_GET_VEHICLE_VARIABLE, tc::VAR_SPEED, &id)
        .unwrap();
    assert!(v.as_f64().unwrap() >= 0.0);

    let bytes = fixture("error_status.bin");
    let mut r = Response::from_body(body(&bytes));
    let e = r
        .get_answer(
            tc::CMD_GET_VEHICLE_VARIABLE,
            tc::VAR_SPEED,
            "no_such_vehicle",
        )
        .unwrap_err();
    assert!(matches!(e, TraciError::Command { .. }), "{e}");
    assert!(e.to_string().contains("no_such_vehicle"));
}

#[test]
fn fixture_subscribe_request_matches_our_encoder() {
    let id = String::from_utf8(fixture("get_speed.id")).unwrap();
    let mut w = Writer::new();
    w.subscribe_command(
        tc::CMD_SUBSCRIBE_VEHICLE_VARIABLE,
        -1_073_741_824.0,
        -1_073_741_824.0,
        &id,
        &destine_sim::traci::subscription::VEHICLE_VARS,
    )
    .unwrap();
    assert_eq!(
        w.finish_message().unwrap(),
        fixture("subscribe_request.bin")
    );
}

/// Decode a whole answer the way the client does, ignoring the result.
fn decode_all(bytes: &[u8]) {
    let _ = split_message(bytes);
    let mut r = Reader::new(bytes);
    let _ = r.value();
    let mut r = Reader::new(bytes);
    let _ = r.subscription_result();
    let mut r = Response::from_body(bytes);
    let _ = r.status(tc::CMD_SIMSTEP, "", 0);
    if let Ok(n) = r.i32() {
        for _ in 0..n.clamp(0, 64) {
            if r.subscription().is_err() {
                break;
            }
        }
    }
}

fn arb_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        any::<u8>().prop_map(Value::UByte),
        any::<i8>().prop_map(Value::Byte),
        any::<i32>().prop_map(Value::Int),
        any::<f64>()
            .prop_filter("NaN never equals itself", |f| !f.is_nan())
            .prop_map(Value::Double),
        ".{0,20}".prop_map(Value::String),
        prop::collection::vec(".{0,8}", 0..5).prop_map(Value::StringList),
        (any::<i32>(), any::<i32>()).prop_map(|(x, y)| Value::Position2D {
            x: f64::from(x),
            y: f64::from(y)
        }),
        any::<[u8; 4]>().prop_map(|[r, g, b, a]| Value::Color { r, g, b, a }),
    ];
    leaf.prop_recursive(3, 24, 6, |inner| {
        prop::collection::vec(inner, 0..6).prop_map(Value::Compound)
    })
}

proptest! {
    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        decode_all(&bytes);
    }

    #[test]
    fn truncated_fixtures_never_panic(cut in 0usize..511, flip in 0usize..511, bit in 0u8..8) {
        for name in ["step_with_subscriptions.bin", "get_version.bin", "error_status.bin"] {
            let mut bytes = fixture(name);
            let cut = cut.min(bytes.len());
            decode_all(&bytes[..cut]);
            decode_all(&bytes[4.min(cut)..cut]);
            let i = flip % bytes.len();
            bytes[i] ^= 1 << bit;
            decode_all(&bytes);
            decode_all(&bytes[4..]);
        }
    }

    #[test]
    fn values_round_trip(v in arb_value()) {
        let mut w = Writer::new();
        w.value(&v).unwrap();
        let bytes = w.into_bytes();
        let mut r = Reader::new(&bytes);
        prop_assert_eq!(r.value().unwrap(), v);
        prop_assert!(r.is_at_end());
    }

    #[test]
    fn partial_messages_wait_for_more(len in 0usize..300) {
        let mut w = Writer::new();
        w.get_command(0xa4, 0x42, &"v".repeat(len), None).unwrap();
        let msg = w.finish_message().unwrap();
        for cut in [0, 1, 3, 4, msg.len() / 2, msg.len() - 1] {
            prop_assert_eq!(split_message(&msg[..cut]).unwrap(), None);
        }
        prop_assert!(split_message(&msg).unwrap().is_some());
    }
}
