//! `destine run`: one scenario through the closed loop.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use destine_predictor::{AgentKind, Predictor};
use destine_sim::backend::BackendKind;
use destine_sim::driver::{Driver, DriverOptions, RunSummary};
use destine_sim::ego::controller::{EgoConfig, EgoSelect, PlannerKind};
use destine_sim::net::RoadMap;
use destine_sim::record::Recorder;
use destine_sim::scenario::{RunWindow, Scenario};
use destine_sim::sumo::{find_sumo, SumoOptions};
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
    /// libsumo (in this process) or traci (a sumo child over TCP).
    pub backend: BackendKind,
    /// Seconds to wait for sumo's answer to one step before calling it hung
    /// (default 60).
    pub sumo_timeout_s: Option<f64>,
    pub progress: bool,
    /// Behaviours to inject.
    pub behaviours: Vec<destine_sim::behaviour::BehaviourSpec>,
    /// An ego and its planner (issue #15), absent: none.
    pub ego: Option<EgoConfig>,
    /// Agent kinds left out of the predictor's scene (`--hide`).
    pub hidden_kinds: Vec<AgentKind>,
}

/// The ego of a run: `--ego` (else the scenario's) with `--planner`.
pub fn ego_config(ego: Option<&str>, planner: PlannerKind) -> anyhow::Result<Option<EgoConfig>> {
    let Some(ego) = ego else {
        return Ok(None);
    };
    let select: EgoSelect = ego.parse().map_err(anyhow::Error::msg)?;
    Ok(Some(EgoConfig::new(select, planner)))
}

impl RunPlan {
    /// The run's time span, checked: the warm-up must leave something to
    /// score. Called before anything starts.
    pub fn window(&self) -> anyhow::Result<RunWindow> {
        let what = format!("{} seed {}", self.scenario.name, self.seed);
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            bail!(
                "{what}: duration {} s is not a positive number of seconds",
                self.duration_s
            );
        }
        if !(self.warmup_s.is_finite() && self.warmup_s >= 0.0) {
            bail!(
                "{what}: warm-up {} s is not a number of seconds >= 0",
                self.warmup_s
            );
        }
        if self.predict_every == 0 {
            bail!("{what}: predict_every must be at least 1");
        }
        let window = self.scenario.run_window(self.duration_s)?;
        if self.warmup_s >= window.duration_s() {
            let cut = if window.cut_by_config {
                format!(
                    " (the configuration's <end> {} s stops it {} s after its <begin>)",
                    window.end_s,
                    window.duration_s()
                )
            } else {
                String::new()
            };
            bail!(
                "{what}: the warm-up ({} s) is at least as long as the run ({} s){cut}: nothing \
                 would be scored; shorten the warm-up (--warmup-s) or lengthen the run \
                 (--duration-s)",
                self.warmup_s,
                window.duration_s()
            );
        }
        Ok(window)
    }
}

/// Fail now, not after the run, when `path` cannot be written: create its
/// folder and open it for writing (a file that was not there is removed
/// again).
pub fn check_writable(path: &Path) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let existed = path.exists();
    std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(path)
        .with_context(|| format!("{} is not writable", path.display()))?;
    if !existed {
        let _ = std::fs::remove_file(path);
    }
    Ok(())
}

/// The chain of causes of `e` in one line, without a backtrace; a cause
/// that its parent's message already spells out is not repeated.
pub fn error_text(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let c = cause.to_string();
        if !text.contains(&c) {
            if !text.is_empty() {
                text.push_str(": ");
            }
            text.push_str(&c);
        }
    }
    text
}

/// Run one scenario. The summary is written (and returned) also when the run
/// is cut short (sumo died or hung, SIGINT or SIGTERM), marked `complete:
/// false`; the error then follows.
///
/// `duration_s` and `warmup_s` count from the configuration's `<begin>`, and
/// the run stops early at its `<end>` (see [`Scenario::run_window`]).
pub fn run_plan(
    plan: &RunPlan,
    predictor: Option<&dyn Predictor>,
) -> anyhow::Result<(RunSummary, Option<anyhow::Error>)> {
    let window = plan.window()?;
    if let Some(p) = &plan.summary {
        check_writable(p).context("--summary")?;
    }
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
    opts.extra_args = vec!["--end".into(), window.end_s.to_string()];
    if plan.ego.is_some() {
        opts.extra_args.extend(
            destine_sim::sumo::EGO_SUMO_ARGS
                .iter()
                .map(|a| a.to_string()),
        );
    }
    if let Some(t) = plan.sumo_timeout_s {
        opts.connect.read_timeout = Some(std::time::Duration::from_secs_f64(t));
    }
    if let Some(rec) = &plan.record {
        opts.log = Some(rec.with_extension("sumo.log"));
    }
    let sumo = destine_sim::backend::launch(plan.backend, &install, &opts)?;
    let driver_opts = DriverOptions {
        predict_every: plan.predict_every,
        // The driver compares absolute simulation times.
        warmup_s: window.begin_s + plan.warmup_s,
        hidden_kinds: plan.hidden_kinds.clone(),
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
    // Behaviour start times count from the begin time too.
    let mut behaviours = plan.behaviours.clone();
    for b in &mut behaviours {
        b.start_s += window.begin_s;
    }
    driver.set_schedule(behaviours);
    if let Some(ego) = &plan.ego {
        driver.set_ego(ego.clone());
    }
    let sumo_version = driver.sumo().version().to_string();
    let predictor_name = predictor.map_or("none", |p| p.name());
    driver.log_run_info(&serde_json::json!({
        "scenario": plan.scenario.name,
        "sumocfg": plan.scenario.sumocfg,
        "seed": plan.seed,
        "predictor": predictor_name,
        "predictor_info": predictor.map(|p| p.info()),
        "begin_s": window.begin_s,
        "end_s": window.end_s,
        "duration_s": window.duration_s(),
        "warmup_s": plan.warmup_s,
        "predict_every": plan.predict_every,
        "behaviours": plan.behaviours.len(),
        "ego": plan.ego.as_ref().map(|e| e.select.to_string()),
        "planner": plan.ego.as_ref().map(|e| e.planner.name()),
        "sumo_version": sumo_version,
        "backend": plan.backend.name(),
        "hidden": plan.hidden_kinds.iter().map(|k| k.as_str()).collect::<Vec<_>>(),
    }))?;
    if let Some(info) = predictor.map(|p| p.info()).filter(|i| !i.trained) {
        driver.event(
            &format!(
                "{} is UNTRAINED: it predicts with random weights",
                info.name
            ),
            "WARN",
        )?;
    }
    if window.cut_by_config {
        driver.event(
            &format!(
                "the configuration ends at {} s: the run is {} s, not {} s",
                window.end_s,
                window.duration_s(),
                plan.duration_s
            ),
            "WARN",
        )?;
    }
    driver.event(
        &format!(
            "started {} seed {} with predictor {predictor_name} for {} s from {} s",
            plan.scenario.name,
            plan.seed,
            window.duration_s(),
            window.begin_s
        ),
        "INFO",
    )?;
    let steps = window.steps(destine_predictor::DT_S);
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
        if let Some(sig) = crate::signals::received() {
            failure = Some(anyhow::anyhow!(crate::signals::interrupted_text(sig)));
            break;
        }
        match driver.step() {
            Ok(r) => {
                bar.inc(1);
                if r.step % 10 == 0 {
                    let rtf =
                        (r.time_s - window.begin_s) / started.elapsed().as_secs_f64().max(1e-9);
                    bar.set_message(format!("{rtf:.1}x real time, {} agents", r.agents));
                }
                if r.finished {
                    break;
                }
            }
            Err(e) => {
                // A signal that also reached sumo (its process group) ends
                // its connection: the signal is the cause.
                failure = Some(match crate::signals::received() {
                    Some(sig) => anyhow::anyhow!(crate::signals::interrupted_text(sig)),
                    None => anyhow::Error::new(e),
                });
                break;
            }
        }
    }
    bar.finish_and_clear();
    let (summary, written) = driver.finish(failure.as_ref().map(error_text));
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
