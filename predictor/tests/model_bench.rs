//! The benchmark helpers run and return sane numbers. Timings themselves are
//! measured with `destine bench predictor`, never asserted here.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use destine_predictor::model::bench_predict;
use destine_predictor::train::bench_train;

#[test]
fn bench_helpers_run() {
    let (ms, flops) = bench_predict("cpu", 8, 1).unwrap();
    assert!(ms.is_finite() && ms > 0.0);
    // The FLOP count grows with the scene: more agents, more products.
    let (_, flops32) = bench_predict("cpu", 32, 1).unwrap();
    assert!(
        flops > 1_000_000 && flops32 > 2 * flops,
        "{flops} {flops32}"
    );
    let sps = bench_train("cpu", 2, 4, 1).unwrap();
    assert!(sps.is_finite() && sps > 0.0);
    assert!(bench_predict("no_such_preset", 8, 1).is_err());
}
