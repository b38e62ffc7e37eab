//! `destine run`: one scenario through the closed loop.

use std::path::{Path, PathBuf};

use anyhow::Context;
use destine_predictor::Predictor;
use destine_sim::driver::{Driver, DriverOptions, RunSummary};
use destine_sim::net::RoadMap;
use destine_sim::record::Recorder;
use destine_sim::scenario::Scenario;
use destine_sim::sumo::{find_sumo, SumoOptions, SumoProcess};
use indicatif::{ProgressBar, ProgressStyle};

/// Everything one closed-loop run needs.
#[derive(Debug, Clone)]
pub struct RunPlan {
    pub scenario: Scenario,
    pub seed: u64,
    pub duration_s: f64,
    pub warmup_s: f64,
    pub predict_every: u64,
    pub record: Option<PathBuf>,
    pub summary: Option<PathBuf>,
    pub sumo: Option<PathBuf>,
    pub progress: bool,
    /// Behaviours to inject.
    pub behaviours: Vec<destine_sim::behaviour::BehaviourSpec>,
}

/// Run one scenario. The summary is written (and returned) also when the run
/// is cut short, marked `complete: false`; the error then follows.
pub fn run_plan(
    plan: &RunPlan,
    predictor: Option<&dyn Predictor>,
) -> anyhow::Result<(RunSummary, Option<anyhow::Error>)> {
    let install = find_sumo(plan.sumo.as_deref())?;
    let net = plan.scenario.net_file()?;
    let map = RoadMap::from_file(&net)?;
    let recorder = match &plan.record {
        Some(p) => Some(Recorder::create(
            p,
            &format!("{} seed {}", plan.scenario.name, plan.seed),
        )?),
        None => None,
    };
    let mut opts = SumoOptions::new(&plan.scenario.sumocfg, plan.seed);
    opts.extra_args = vec!["--end".into(), plan.duration_s.to_string()];
    if let Some(rec) = &plan.record {
        opts.log = Some(rec.with_extension("sumo.log"));
    }
    let sumo = SumoProcess::launch(&install, &opts)?;
    let driver_opts = DriverOptions {
        predict_every: plan.predict_every,
        warmup_s: plan.warmup_s,
        ..DriverOptions::default()
    };
    let mut driver = Driver::new(
        sumo,
        map,
        predictor,
        recorder,
        driver_opts,
        &plan.scenario.name,
        plan.seed,
    )?;
    driver.set_schedule(plan.behaviours.clone());
    let sumo_version = driver.sumo().version.clone();
    driver.log_run_info(&serde_json::json!({
        "scenario": plan.scenario.name,
        "sumocfg": plan.scenario.sumocfg,
        "seed": plan.seed,
        "predictor": predictor.map_or("none", |p| p.name()),
        "duration_s": plan.duration_s,
        "warmup_s": plan.warmup_s,
        "predict_every": plan.predict_every,
        "behaviours": plan.behaviours.len(),
        "sumo_version": sumo_version,
    }))?;
    driver.event(
        &format!(
            "started {} seed {} with predictor {} for {} s",
            plan.scenario.name,
            plan.seed,
            predictor.map_or("none", |p| p.name()),
            plan.duration_s
        ),
        "INFO",
    )?;
    let steps = (plan.duration_s / destine_predictor::DT_S).round() as u64;
    let bar = if plan.progress {
        let b = ProgressBar::new(steps);
        b.set_style(
            ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} steps {msg} ({eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b.set_prefix(plan.scenario.name.clone());
        b
    } else {
        ProgressBar::hidden()
    };
    let started = std::time::Instant::now();
    let mut failure = None;
    for _ in 0..steps {
        match driver.step() {
            Ok(r) => {
                bar.inc(1);
                if r.step % 10 == 0 {
                    let rtf = r.time_s / started.elapsed().as_secs_f64().max(1e-9);
                    bar.set_message(format!("{rtf:.1}x real time, {} agents", r.agents));
                }
                if r.finished {
                    break;
                }
            }
            Err(e) => {
                failure = Some(anyhow::Error::new(e));
                break;
            }
        }
    }
    bar.finish_and_clear();
    let (summary, written) = driver.finish(failure.as_ref().map(|e| format!("{e:#}")));
    if let Err(e) = written {
        failure.get_or_insert(anyhow::Error::new(e));
    }
    if let Some(path) = &plan.summary {
        write_json(path, &summary)?;
    }
    Ok((summary, failure))
}

/// Write pretty JSON, creating the folder.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.3}"))
}

/// The table printed after a run (and per row of a suite).
pub fn print_summary_table(rows: &[&RunSummary]) {
    println!(
        "{:<18} {:>5} {:<9} {:>4} {:>6} {:>7} | {:>7} {:>7} {:>6} | {:>7} {:>7} {:>6} {:>6}",
        "scenario",
        "seed",
        "predictor",
        "ok",
        "agents",
        "scored",
        "ADE@1",
        "FDE@1",
        "MR@1",
        "ADE@6",
        "FDE@6",
        "MR@6",
        "HOR%"
    );
    for s in rows {
        let (m1, m6) = (&s.metrics.k1, &s.metrics.k6);
        println!(
            "{:<18} {:>5} {:<9} {:>4} {:>6} {:>7} | {:>7} {:>7} {:>6} | {:>7} {:>7} {:>6} {:>6}",
            s.scenario,
            s.seed,
            s.predictor,
            if s.complete { "yes" } else { "NO" },
            s.agents_seen,
            s.scored,
            fmt_opt(m1.min_ade_m),
            fmt_opt(m1.min_fde_m),
            fmt_opt(m1.miss_rate),
            fmt_opt(m6.min_ade_m),
            fmt_opt(m6.min_fde_m),
            fmt_opt(m6.miss_rate),
            fmt_opt(m1.hor_pct),
        );
    }
}

/// Read a behaviour schedule: a TOML file with `[[behaviours]]` tables.
pub fn read_schedule(path: &Path) -> anyhow::Result<Vec<destine_sim::behaviour::BehaviourSpec>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: toml::Value = toml::from_str(&text).with_context(|| format!("{}", path.display()))?;
    let list = v
        .get("behaviours")
        .with_context(|| format!("{}: no [[behaviours]] tables", path.display()))?;
    destine_sim::behaviour::parse_schedule(list).with_context(|| format!("{}", path.display()))
}
