//! Metrics on hand-computed cases: Argoverse conventions (best mode by FDE,
//! K = 1 uses the most probable mode), masked steps, off-road, aggregation.

use destine_predictor::metrics::{
    ade, de_at, displacement_errors, fde, final_error_along_across, metric_by_name, metric_names,
    metrics_by_name, score_agent, top_k_modes, MetricInput, MetricsAccumulator, MetricsError,
    MetricsSummary,
};
use destine_predictor::{AgentPrediction, AgentState, T_PRED};

const EPS: f64 = 1e-9;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < EPS
}

/// Truth along +x at 1 m per step: `[T, 2]`.
fn truth(t_len: usize) -> Vec<[f64; 2]> {
    (0..t_len).map(|t| [(t + 1) as f64, 0.0]).collect()
}

/// A mode displaced from the truth by `err(t)` along +y.
fn mode(t_len: usize, err: impl Fn(usize) -> f64) -> Vec<[f64; 2]> {
    truth(t_len)
        .into_iter()
        .enumerate()
        .map(|(t, p)| [p[0], p[1] + err(t)])
        .collect()
}

/// Six modes with hand-computable errors (T = 30):
/// - A (p .35): error 0.1 (t+1)        -> ADE 1.55, FDE 3.0
/// - B (p .10): error 2.5              -> ADE 2.5,  FDE 2.5
/// - C (p .20): error 3.0 - 0.1 t      -> ADE 1.55, FDE 0.1  (best by FDE)
/// - D (p .25): error 1.0              -> ADE 1.0,  FDE 1.0  (best by ADE)
/// - E, F (p .05 each): error 10
fn six_modes() -> AgentPrediction {
    let t = T_PRED;
    AgentPrediction {
        id: "a".into(),
        modes: vec![
            mode(t, |t| 0.1 * (t + 1) as f64),
            mode(t, |_| 2.5),
            mode(t, |t| 3.0 - 0.1 * t as f64),
            mode(t, |_| 1.0),
            mode(t, |_| 10.0),
            mode(t, |_| 10.0),
        ],
        scales_m: vec![],
        probabilities: vec![0.35, 0.10, 0.20, 0.25, 0.05, 0.05],
        goals: vec![],
        waypoints: vec![],
    }
}

#[test]
fn single_trajectory_errors() {
    for t_len in [1usize, 10, 30] {
        let g = truth(t_len);
        let p = mode(t_len, |_| 1.0);
        let valid = vec![true; t_len];
        assert!(close(ade(&p, &g, &valid).value, 1.0));
        assert!(close(fde(&p, &g, &valid).value, 1.0));
        let de = displacement_errors(&p, &g, &valid);
        assert_eq!(de.len(), t_len);
        assert!(de.iter().all(|r| r.valid && close(r.value, 1.0)));
        assert_eq!(de_at(&p, &g, &valid, 9).valid, t_len >= 10);
    }
}

#[test]
fn final_error_splits_along_and_across_the_heading() {
    // Truth ends at (30, 0); the prediction ends 2 m short and 1 m to the
    // left of it along +x.
    let t = truth(T_PRED);
    let mut p = t.clone();
    p[T_PRED - 1] = [28.0, 1.0];
    let valid = vec![true; T_PRED];
    let [along, across] = final_error_along_across(&p, &t, &valid, 0.0).unwrap();
    assert!(close(along, -2.0) && close(across, 1.0), "{along} {across}");
    // Seen along +y (heading 90 degrees) the same error is 1 m ahead and 2 m
    // to the left: the prediction lies toward -x, the left of +y.
    let [along, across] =
        final_error_along_across(&p, &t, &valid, std::f64::consts::FRAC_PI_2).unwrap();
    assert!(close(along, 1.0) && close(across, 2.0), "{along} {across}");
    // The last valid truth step decides; with none there is no error.
    let mut masked = valid.clone();
    masked[T_PRED - 1] = false;
    let [along, across] = final_error_along_across(&p, &t, &masked, 0.0).unwrap();
    assert!(close(along, 0.0) && close(across, 0.0), "{along} {across}");
    assert!(final_error_along_across(&p, &t, &[false; T_PRED], 0.0).is_none());
}

#[test]
fn k6_picks_lowest_fde_mode_and_uses_its_ade() {
    let pred = six_modes();
    let g = truth(T_PRED);
    let valid = vec![true; T_PRED];
    let s = score_agent(&MetricInput::new(&pred, &g, &valid, 6, None));
    assert_eq!(s.best_mode, Some(2));
    assert!(close(s.min_fde_m.value, 0.1));
    // minADE is the ADE of the lowest-FDE mode (C), not the lowest ADE (D, 1.0).
    assert!(close(s.min_ade_m.value, 1.55));
    assert!(close(s.miss.value, 0.0));
    // brier = 0.1 + (1 - 0.2)^2
    assert!(close(s.brier_min_fde_m.value, 0.1 + 0.64));
    assert!(close(s.min_de_m[0].value, 2.1));
    assert!(close(s.min_de_m[1].value, 1.1));
    assert!(close(s.min_de_m[2].value, 0.1));
}

#[test]
fn k1_uses_most_probable_mode() {
    let pred = six_modes();
    let g = truth(T_PRED);
    let valid = vec![true; T_PRED];
    let s = score_agent(&MetricInput::new(&pred, &g, &valid, 1, None));
    assert_eq!(s.best_mode, Some(0));
    assert!(close(s.min_fde_m.value, 3.0));
    assert!(close(s.min_ade_m.value, 1.55));
    assert!(close(s.miss.value, 1.0));
    // The single kept mode is renormalized to p = 1: brier = minFDE.
    assert!(close(s.p_best, 1.0));
    assert!(close(s.brier_min_fde_m.value, 3.0));
    assert!(close(s.min_de_m[0].value, 1.0));
    assert!(close(s.min_de_m[1].value, 2.0));
    assert!(close(s.min_de_m[2].value, 3.0));
}

#[test]
fn top_k_orders_by_probability_then_index() {
    assert_eq!(top_k_modes(&[0.2, 0.5, 0.2, 0.1], 3), vec![1, 0, 2]);
    assert_eq!(top_k_modes(&[0.2, 0.5], 6), vec![1, 0]);
    assert_eq!(top_k_modes(&[f64::NAN, 0.1], 1), vec![1]);
}

#[test]
fn fde_tie_goes_to_more_probable_mode() {
    let g = truth(T_PRED);
    let valid = vec![true; T_PRED];
    let pred = AgentPrediction {
        id: "a".into(),
        modes: vec![mode(T_PRED, |_| 1.0), mode(T_PRED, |_| -1.0)],
        scales_m: vec![],
        probabilities: vec![0.4, 0.6],
        goals: vec![],
        waypoints: vec![],
    };
    let s = score_agent(&MetricInput::new(&pred, &g, &valid, 6, None));
    // Candidates are visited most probable first (mode 1), so the tie goes to it.
    assert_eq!(s.best_mode, Some(1));
    assert!(close(s.brier_min_fde_m.value, 1.0 + 0.16));
}

/// Truth valid for steps 0..25 except step 3: FDE is taken at step 24, ADE
/// over the 24 valid steps, minDE@3s (step 30) is not defined.
#[test]
fn masked_steps_are_not_counted() {
    let pred = six_modes();
    let g = truth(T_PRED);
    let mut valid: Vec<bool> = (0..T_PRED).map(|t| t < 25).collect();
    valid[3] = false;
    let s = score_agent(&MetricInput::new(&pred, &g, &valid, 6, None));
    // FDE at step 24: A 2.5, B 2.5, C 0.6, D 1.0 -> C.
    assert_eq!(s.best_mode, Some(2));
    assert!(close(s.min_fde_m.value, 0.6));
    // sum_{t=0..24} (3 - 0.1 t) = 75 - 30 = 45; minus step 3 (2.7) -> 42.3 / 24.
    assert!(close(s.min_ade_m.value, 42.3 / 24.0));
    assert!(s.min_de_m[0].valid && close(s.min_de_m[0].value, 2.1));
    assert!(s.min_de_m[1].valid && close(s.min_de_m[1].value, 1.1));
    assert!(!s.min_de_m[2].valid);

    // A masked step with a huge error changes nothing.
    let mut pred2 = pred.clone();
    pred2.modes[2][3] = [1e6, 1e6];
    pred2.modes[2][27] = [-1e6, 1e6];
    let s2 = score_agent(&MetricInput::new(&pred2, &g, &valid, 6, None));
    // (Debug output: undefined values are NaN, which `==` never equals.)
    assert_eq!(format!("{s:?}"), format!("{s2:?}"));

    // Truth shorter than the prediction behaves like masked tail steps.
    let short = &g[..25];
    let mut short_valid = vec![true; 25];
    short_valid[3] = false;
    let s3 = score_agent(&MetricInput::new(&pred, short, &short_valid, 6, None));
    assert_eq!(format!("{s3:?}"), format!("{s:?}"));

    let mut acc = MetricsAccumulator::new();
    acc.add_agent(&pred, &g, &valid, None);
    acc.add_agent(&pred, &g, &[true; T_PRED], None);
    let sum = acc.summary();
    assert_eq!(sum.k6.count, 2);
    // minDE@3s only from the fully observed agent.
    assert!(close(sum.k6.min_de_3s_m.unwrap_or(f64::NAN), 0.1));
    assert!(close(
        sum.k6.min_fde_m.unwrap_or(f64::NAN),
        (0.6 + 0.1) / 2.0
    ));
}

#[test]
fn fully_masked_agent_is_undefined_and_not_counted() {
    let pred = six_modes();
    let g = truth(T_PRED);
    let valid = vec![false; T_PRED];
    let s = score_agent(&MetricInput::new(&pred, &g, &valid, 6, None));
    assert_eq!(s.best_mode, None);
    assert!(!s.min_fde_m.valid && !s.min_ade_m.valid && !s.miss.valid);
    let mut acc = MetricsAccumulator::new();
    acc.add_agent(&pred, &g, &valid, None);
    let sum = acc.summary();
    assert_eq!(sum.k1.count, 0);
    assert_eq!(sum.k6.min_ade_m, None);
    assert_eq!(sum.k6.hor_pct, None);
}

#[test]
fn offroad_uses_top1_points_at_valid_steps() {
    let pred = six_modes();
    let g = truth(T_PRED);
    let valid = vec![true; T_PRED];
    let road = |p: [f64; 2]| p[1].abs() < 1.55;
    // Top-1 is A (error 0.1 (t+1)): outside for t+1 >= 16, 15 of 30 points.
    let s = score_agent(&MetricInput::new(&pred, &g, &valid, 6, Some(&road)));
    let c = s.offroad.unwrap_or_default();
    assert_eq!((c.points_checked, c.points_outside), (30, 15));

    let inside = AgentPrediction {
        modes: vec![mode(T_PRED, |_| 0.0)],
        probabilities: vec![1.0],
        ..pred.clone()
    };
    let mut acc = MetricsAccumulator::new();
    acc.add_agent(&pred, &g, &valid, Some(&road));
    acc.add_agent(&inside, &g, &valid, Some(&road));
    // Masked points are not checked: only 10 valid steps, all inside for A.
    let short_valid: Vec<bool> = (0..T_PRED).map(|t| t < 10).collect();
    acc.add_agent(&pred, &g, &short_valid, Some(&road));
    let sum = acc.summary();
    for k in [sum.k1, sum.k6] {
        assert!(close(k.hor_pct.unwrap_or(f64::NAN), 100.0 / 3.0));
        assert!(close(k.sor_pct.unwrap_or(f64::NAN), 100.0 * 15.0 / 70.0));
    }
}

/// Summaries equal up to the order of float additions.
fn assert_close(a: &MetricsSummary, b: &MetricsSummary) {
    let va = serde_json::to_value(a).unwrap_or_default();
    let vb = serde_json::to_value(b).unwrap_or_default();
    for k in ["k1", "k6"] {
        for name in metric_names().into_iter().chain(["count"]) {
            let (x, y) = (&va[k][name], &vb[k][name]);
            match (x.as_f64(), y.as_f64()) {
                (Some(x), Some(y)) => assert!((x - y).abs() < 1e-12, "{k}.{name}: {x} vs {y}"),
                _ => assert_eq!(x, y, "{k}.{name}"),
            }
        }
    }
}

#[test]
fn merged_accumulators_equal_one_accumulator() {
    let pred = six_modes();
    let g = truth(T_PRED);
    let masks: Vec<Vec<bool>> = vec![
        vec![true; T_PRED],
        (0..T_PRED).map(|t| t < 12).collect(),
        (0..T_PRED).map(|t| t % 2 == 0).collect(),
    ];
    let road = |p: [f64; 2]| p[1].abs() < 2.0;
    let mut all = MetricsAccumulator::new();
    let mut a = MetricsAccumulator::new();
    let mut b = MetricsAccumulator::new();
    for (i, m) in masks.iter().enumerate() {
        all.add_agent(&pred, &g, m, Some(&road));
        if i == 0 {
            a.add_agent(&pred, &g, m, Some(&road));
        } else {
            b.add_agent(&pred, &g, m, Some(&road));
        }
    }
    a.merge(&b);
    assert_close(&a.summary(), &all.summary());
    assert_eq!(a.k6.agents, 3);
    // Accumulators survive JSON (shards written to disk, merged later).
    let json = serde_json::to_string(&a).unwrap_or_default();
    let back: MetricsAccumulator = serde_json::from_str(&json).unwrap_or_default();
    assert_eq!(back, a);
}

#[test]
fn summary_json_has_exactly_the_documented_keys() {
    let mut acc = MetricsAccumulator::new();
    acc.add_agent(&six_modes(), &truth(T_PRED), &[true; T_PRED], None);
    let v = serde_json::to_value(acc.summary()).unwrap_or_default();
    for k in ["k1", "k6"] {
        let obj = v[k].as_object().cloned().unwrap_or_default();
        let mut keys: Vec<&str> = obj.keys().map(String::as_str).collect();
        keys.sort_unstable();
        let mut want = vec![
            "count",
            "min_ade_m",
            "min_fde_m",
            "miss_rate",
            "brier_min_fde_m",
            "min_de_1s_m",
            "min_de_2s_m",
            "min_de_3s_m",
            "hor_pct",
            "sor_pct",
        ];
        want.sort_unstable();
        assert_eq!(keys, want);
    }
    assert!(close(
        v["k1"]["miss_rate"].as_f64().unwrap_or(f64::NAN),
        1.0
    ));
    assert!(v["k1"]["hor_pct"].is_null());
}

#[test]
fn registry_maps_names_and_rejects_unknown() {
    let pred = six_modes();
    let g = truth(T_PRED);
    let valid = vec![true; T_PRED];
    let road = |p: [f64; 2]| p[1].abs() < 1.55;
    let input = MetricInput::new(&pred, &g, &valid, 1, Some(&road));
    // `None`: undefined (past the 3 s horizon of this input).
    let expect = [
        ("min_ade_m", Some(1.55)),
        ("min_fde_m", Some(3.0)),
        ("miss_rate", Some(1.0)),
        ("brier_min_fde_m", Some(3.0)),
        ("min_de_1s_m", Some(1.0)),
        ("min_de_2s_m", Some(2.0)),
        ("min_de_3s_m", Some(3.0)),
        ("min_de_4s_m", None),
        ("min_de_5s_m", None),
        ("min_de_6s_m", None),
        ("hor_pct", Some(100.0)),
        ("sor_pct", Some(50.0)),
    ];
    assert_eq!(metric_names().len(), expect.len());
    for (name, value) in expect {
        let f = metric_by_name(name).map_err(|e| e.to_string());
        let r = f.map(|f| f(&input));
        match value {
            Some(value) => assert!(
                matches!(r, Ok(r) if r.valid && close(r.value, value)),
                "{name}: {r:?}"
            ),
            None => assert!(matches!(r, Ok(r) if !r.valid), "{name}: {r:?}"),
        }
    }
    match metric_by_name("min_fde") {
        Err(MetricsError::UnknownMetric { name, known }) => {
            assert_eq!(name, "min_fde");
            assert!(known.contains(&"min_fde_m"));
        }
        Ok(_) => panic!("unknown metric accepted"),
    }
    assert!(metrics_by_name(&["min_ade_m", "nope"]).is_err());
    assert_eq!(
        metrics_by_name(&["min_ade_m", "sor_pct"])
            .map(|v| v.len())
            .ok(),
        Some(2)
    );
}

#[test]
fn add_agent_states_matches_arrays() {
    let pred = six_modes();
    let g = truth(T_PRED);
    let states: Vec<AgentState> = g
        .iter()
        .enumerate()
        .map(|(t, p)| AgentState {
            x_m: p[0],
            y_m: p[1],
            heading_rad: 0.0,
            speed_mps: 10.0,
            valid: t != 7,
        })
        .collect();
    let mut valid = vec![true; T_PRED];
    valid[7] = false;
    let mut a = MetricsAccumulator::new();
    let mut b = MetricsAccumulator::new();
    a.add_agent_states(&pred, &states, None);
    b.add_agent(&pred, &g, &valid, None);
    assert_eq!(a, b);
}

/// AV2's 6 s horizon (60 steps): minDE at every whole second, the summary
/// keys min_de_4s_m..6s_m, which a 3 s summary leaves out; a 3 s score keeps
/// its three minDE entries in JSON (recordings and shard files unchanged).
#[test]
fn a_six_second_horizon_reports_min_de_at_every_second() {
    let t_len = 60;
    // Error 0.1 (t + 1) m at step t: minDE@s = 0.1 x 10 s = s metres.
    let pred = AgentPrediction {
        id: "a".into(),
        modes: vec![mode(t_len, |t| 0.1 * (t + 1) as f64), mode(t_len, |_| 7.0)],
        scales_m: vec![],
        probabilities: vec![0.6, 0.4],
        goals: vec![],
        waypoints: vec![],
    };
    let g = truth(t_len);
    let valid = vec![true; t_len];
    let s = score_agent(&MetricInput::new(&pred, &g, &valid, 6, None));
    assert_eq!(s.best_mode, Some(0));
    assert!(close(s.min_fde_m.value, 6.0));
    // ADE: mean of 0.1 (t + 1) over t = 0..59 = 0.1 x 30.5.
    assert!(close(s.min_ade_m.value, 3.05));
    for (i, r) in s.min_de_m.iter().enumerate() {
        assert!(r.valid && close(r.value, (i + 1) as f64), "{i}: {r:?}");
    }
    let mut acc = MetricsAccumulator::new();
    acc.add_agent(&pred, &g, &valid, None);
    let v = serde_json::to_value(acc.summary()).unwrap_or_default();
    for (sec, key) in [
        (4.0, "min_de_4s_m"),
        (5.0, "min_de_5s_m"),
        (6.0, "min_de_6s_m"),
    ] {
        assert!(
            close(v["k6"][key].as_f64().unwrap_or(f64::NAN), sec),
            "{key}: {v}"
        );
    }
    let json = serde_json::to_string(&acc).unwrap_or_default();
    let back: MetricsAccumulator = serde_json::from_str(&json).unwrap_or_default();
    assert_eq!(back, acc);
    let score_json = serde_json::to_value(s).unwrap_or_default();
    assert_eq!(score_json["min_de_m"].as_array().map(Vec::len), Some(6));

    // The same prediction scored over its first 3 s.
    let s3 = score_agent(&MetricInput::new(&pred, &g[..30], &valid[..30], 6, None));
    let score_json = serde_json::to_value(s3).unwrap_or_default();
    assert_eq!(score_json["min_de_m"].as_array().map(Vec::len), Some(3));
    let back: destine_predictor::metrics::AgentScore =
        serde_json::from_value(score_json).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(format!("{back:?}"), format!("{s3:?}"));
    let mut acc3 = MetricsAccumulator::new();
    acc3.add_scores(&s3, &s3);
    let v = serde_json::to_value(acc3.summary()).unwrap_or_default();
    assert!(v["k6"].get("min_de_4s_m").is_none(), "{v}");
    let v = serde_json::to_value(acc3).unwrap_or_default();
    assert_eq!(v["k6"]["min_de_m"].as_array().map(Vec::len), Some(3));
}
