//! `inspect`, the headless review of a recording read by [`super::read`]:
//! summary metrics recomputed from the recorded per-prediction scores
//! ([`ScoreRow`]s), checked against the recording's `summary`, the worst
//! predictions and the events.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use destine_predictor::dataset::object_type_from_agent_kind;
use destine_predictor::metrics::{MetricsAccumulator, MetricsSummary};
use destine_predictor::AgentKind;
use serde::{Deserialize, Serialize};

use super::read::{read_recording_with_steps, EntityInfo, Range, RecordingContents, RrdReadError};
use super::scores::ScoreRow;

/// How many worst predictions [`inspect`] lists.
pub const WORST_COUNT: usize = 10;

// ---------------------------------------------------------------------------
// inspect.

/// One of the worst predictions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorstCase {
    pub agent: String,
    pub made_step: u64,
    pub made_time_s: f64,
    pub matured_step: Option<i64>,
    pub matured_time_s: Option<f64>,
    pub behaviour: String,
    pub k6_min_fde_m: f64,
    pub k6_min_ade_m: Option<f64>,
    pub k6_best_mode: Option<usize>,
    pub k6_p_best: Option<f64>,
    pub k6_miss: bool,
    pub k1_min_fde_m: Option<f64>,
}

/// A recorded event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub sim_time_s: Option<f64>,
    pub step: Option<i64>,
    pub level: String,
    pub text: String,
}

/// How the recomputed metrics compare with the recording's `summary`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SummaryCheck {
    /// Whether the recording has a `summary` (that parses as JSON).
    pub present: bool,
    /// `metrics`, `by_behaviour`, `by_class` and `scored` agree (within 1e-9 relative);
    /// `None` without a summary.
    pub matches: Option<bool>,
    /// Where they differ: `key: recorded vs recomputed`.
    pub mismatches: Vec<String>,
}

/// The headless review of one recording: the run summary's keys (DESIGN.md)
/// recomputed from the recording alone, plus the worst predictions and the
/// events.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InspectReport {
    pub file: String,
    pub scenario: Option<String>,
    pub seed: Option<u64>,
    pub predictor: Option<String>,
    /// False when the recording has no `summary`, the summary says the run
    /// was cut short, or the file is truncated.
    pub complete: bool,
    pub truncated: bool,
    /// The last `step` (the driver counts steps from 1).
    pub steps: u64,
    /// The last `sim_time`, seconds.
    pub sim_time_s: f64,
    /// The `sim_time` range, seconds.
    pub sim_time_range_s: Option<Range<f64>>,
    /// From the recording's `summary`, when there is one.
    pub wall_s: Option<f64>,
    pub agents_seen: usize,
    /// Scored predictions (in the `scores` rows).
    pub scored: usize,
    pub metrics: MetricsSummary,
    pub by_behaviour: BTreeMap<String, MetricsSummary>,
    /// By AV2 object type (`vehicle`, `bus`, `motorcyclist`, `cyclist`,
    /// `pedestrian`), from each agent's recorded class id.
    pub by_class: BTreeMap<String, MetricsSummary>,
    /// `scores` rows (steps) that could not be read (not counted).
    pub unreadable_scores: usize,
    pub summary_check: SummaryCheck,
    /// The recording's `summary`, as written by `run`.
    pub recorded_summary: Option<serde_json::Value>,
    /// The last value of each `metrics/...` and `ego/...` scalar.
    pub metrics_last: BTreeMap<String, f64>,
    /// The worst predictions by K = 6 minFDE, worst first.
    pub worst: Vec<WorstCase>,
    /// The ego's report from the recording's `summary` (its collisions and
    /// closest calls), for runs with an ego.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ego: Option<crate::ego::controller::EgoReport>,
    pub events: Vec<Event>,
    /// The recording's entities, grouped by kind: paths with the agent id
    /// replaced by `*` (`agents/*/modes`), each with how many there are and
    /// what was logged to them.
    pub entities: BTreeMap<String, EntityGroup>,
}

/// Entities of one kind (see [`InspectReport::entities`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EntityGroup {
    pub count: usize,
    pub archetypes: BTreeSet<String>,
    pub components: BTreeSet<String>,
}

/// `agents/<id>/rest` -> `agents/*/rest`; other paths unchanged.
pub fn entity_kind(path: &str) -> String {
    match path.strip_prefix("agents/") {
        Some(rest) => match rest.split_once('/') {
            Some((_, tail)) => format!("agents/*/{tail}"),
            None => "agents/*".to_owned(),
        },
        None => path.to_owned(),
    }
}

fn group_entities(entities: &BTreeMap<String, EntityInfo>) -> BTreeMap<String, EntityGroup> {
    let mut out: BTreeMap<String, EntityGroup> = BTreeMap::new();
    for (path, info) in entities {
        let g = out.entry(entity_kind(path)).or_default();
        g.count += 1;
        g.archetypes.extend(info.archetypes.iter().cloned());
        g.components.extend(info.components.iter().cloned());
    }
    out
}

fn json_str(v: Option<&serde_json::Value>, key: &str) -> Option<String> {
    v.and_then(|v| v.get(key))
        .and_then(|x| x.as_str())
        .map(str::to_owned)
}

fn json_u64(v: Option<&serde_json::Value>, key: &str) -> Option<u64> {
    v.and_then(|v| v.get(key)).and_then(|x| x.as_u64())
}

fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-12)
}

/// Compares a recorded JSON value with a recomputed one; lists differences.
fn compare_json(
    key: &str,
    recorded: &serde_json::Value,
    recomputed: &serde_json::Value,
    out: &mut Vec<String>,
) {
    use serde_json::Value;
    match (recorded, recomputed) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                let sub = format!("{key}.{k}");
                match (a.get(k), b.get(k)) {
                    (Some(x), Some(y)) => compare_json(&sub, x, y, out),
                    (Some(x), None) => out.push(format!("{sub}: {x} vs (absent)")),
                    (None, Some(y)) => out.push(format!("{sub}: (absent) vs {y}")),
                    (None, None) => {}
                }
            }
        }
        (Value::Number(a), Value::Number(b)) => {
            let same = match (a.as_f64(), b.as_f64()) {
                (Some(x), Some(y)) => close(x, y),
                _ => a == b,
            };
            if !same {
                out.push(format!("{key}: {a} vs {b}"));
            }
        }
        (a, b) => {
            if a != b {
                out.push(format!("{key}: {a} vs {b}"));
            }
        }
    }
}

/// Builds the report of already read contents (see [`inspect`]).
pub fn inspect_contents(contents: &RecordingContents) -> InspectReport {
    let run: Option<serde_json::Value> = contents
        .run_json
        .as_deref()
        .and_then(|t| serde_json::from_str(t).ok());
    let summary: Option<serde_json::Value> = contents
        .summary_json
        .as_deref()
        .and_then(|t| serde_json::from_str(t).ok());

    let mut overall = MetricsAccumulator::new();
    let mut by_behaviour: BTreeMap<String, MetricsAccumulator> = BTreeMap::new();
    let mut by_class: BTreeMap<String, MetricsAccumulator> = BTreeMap::new();
    let records = &contents.scores;
    for r in records {
        let class = contents
            .agent_classes
            .get(&r.agent)
            .and_then(|&c| AgentKind::ALL.get(usize::from(c)))
            .map_or("unknown", |&k| object_type_from_agent_kind(k).as_str());
        for acc in [
            &mut overall,
            by_behaviour.entry(r.behaviour.clone()).or_default(),
            by_class.entry(class.to_owned()).or_default(),
        ] {
            acc.add_scores(&r.k1, &r.k6);
            acc.diversity_m.add(r.diversity_m);
        }
    }
    let metrics = overall.summary();
    let summaries = |m: BTreeMap<String, MetricsAccumulator>| -> BTreeMap<String, MetricsSummary> {
        m.into_iter().map(|(k, v)| (k, v.summary())).collect()
    };
    let by_behaviour = summaries(by_behaviour);
    let by_class = summaries(by_class);
    let scored = records.len();

    // Worst by K = 6 minFDE; ties keep time order.
    let mut ranked: Vec<(f64, &ScoreRow)> = records
        .iter()
        .filter_map(|r| {
            r.k6.min_fde_m
                .get()
                .filter(|v| v.is_finite())
                .map(|v| (v, r))
        })
        .collect();
    ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
    let worst = ranked
        .into_iter()
        .take(WORST_COUNT)
        .map(|(fde, r)| WorstCase {
            agent: r.agent.clone(),
            made_step: r.made_step,
            made_time_s: r.made_time_s,
            matured_step: i64::try_from(r.matured_step).ok(),
            matured_time_s: Some(r.matured_time_s).filter(|t| t.is_finite()),
            behaviour: r.behaviour.clone(),
            k6_min_fde_m: fde,
            k6_min_ade_m: r.k6.min_ade_m.get(),
            k6_best_mode: r.k6.best_mode,
            k6_p_best: Some(r.k6.p_best).filter(|p| p.is_finite()),
            k6_miss: r.k6.miss.get().is_some_and(|m| m > 0.5),
            k1_min_fde_m: r.k1.min_fde_m.get(),
        })
        .collect();

    let mut check = SummaryCheck {
        present: summary.is_some(),
        ..SummaryCheck::default()
    };
    if let Some(s) = &summary {
        let mut mism = Vec::new();
        let pairs = [
            ("metrics", serde_json::to_value(metrics).ok()),
            ("by_behaviour", serde_json::to_value(&by_behaviour).ok()),
            ("by_class", serde_json::to_value(&by_class).ok()),
            ("scored", Some(serde_json::Value::from(scored))),
        ];
        for (key, mine) in pairs {
            match (s.get(key), mine) {
                (Some(rec), Some(mine)) => compare_json(key, rec, &mine, &mut mism),
                // Summaries leave out an empty `by_class`, and older ones
                // have none: it is checked where it is present.
                (None, _) if key == "by_class" => {}
                (None, _) => mism.push(format!("{key}: absent from the summary")),
                (_, None) => mism.push(format!("{key}: could not be recomputed")),
            }
        }
        check.matches = Some(mism.is_empty());
        check.mismatches = mism;
    }

    let summary_complete = summary
        .as_ref()
        .and_then(|s| s.get("complete"))
        .and_then(|c| c.as_bool())
        .unwrap_or(false);
    let events = contents
        .events
        .iter()
        .map(|e| Event {
            sim_time_s: e.sim_time_s,
            step: e.step,
            level: e.level.clone().unwrap_or_else(|| "INFO".to_owned()),
            text: e.text.clone(),
        })
        .collect();
    let ego = summary
        .as_ref()
        .and_then(|s| s.get("ego"))
        .and_then(|e| serde_json::from_value(e.clone()).ok());
    InspectReport {
        file: contents.path.display().to_string(),
        scenario: json_str(run.as_ref(), "scenario")
            .or_else(|| json_str(summary.as_ref(), "scenario")),
        seed: json_u64(run.as_ref(), "seed").or_else(|| json_u64(summary.as_ref(), "seed")),
        predictor: json_str(run.as_ref(), "predictor")
            .or_else(|| json_str(summary.as_ref(), "predictor")),
        complete: summary_complete && !contents.truncated,
        truncated: contents.truncated,
        steps: contents
            .step_range
            .map_or(0, |r| u64::try_from(r.max).unwrap_or(0)),
        sim_time_s: contents.sim_time_range_s.map_or(0.0, |r| r.max),
        sim_time_range_s: contents.sim_time_range_s,
        wall_s: summary
            .as_ref()
            .and_then(|s| s.get("wall_s"))
            .and_then(|w| w.as_f64()),
        agents_seen: contents.agents.len(),
        scored,
        metrics,
        by_behaviour,
        by_class,
        unreadable_scores: contents.unreadable_scores.len(),
        summary_check: check,
        recorded_summary: summary,
        metrics_last: contents
            .metrics_last
            .iter()
            .map(|(k, v)| (k.clone(), v.value))
            .collect(),
        worst,
        ego,
        events,
        entities: group_entities(&contents.entities),
    }
}

/// Reads a recording and reviews it (see [`InspectReport`]); a file with no
/// step is an error ([`check_has_steps`](super::read::check_has_steps)).
pub fn inspect(path: &Path) -> Result<InspectReport, RrdReadError> {
    read_recording_with_steps(path).map(|c| inspect_contents(&c))
}
