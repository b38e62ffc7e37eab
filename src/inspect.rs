//! `destine inspect F.rrd [--json] [--png DIR]`: headless review of a
//! recording, from the recording alone (see `destine_sim::rrd_read`).

use std::path::PathBuf;

use anyhow::Context;
use destine_predictor::metrics::{KMetrics, MetricsSummary};
use destine_sim::rrd_read::{self, InspectReport};

/// Appends one formatted line to a `String`.
macro_rules! out {
    ($s:expr, $($arg:tt)*) => {{
        $s.push_str(&format!($($arg)*));
        $s.push('\n');
    }};
}

/// Writes to stdout; a closed pipe (`| head`) is not an error.
fn emit(text: &str) -> anyhow::Result<()> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r.context("writing to stdout"),
    }
}

#[derive(Debug, clap::Args)]
pub struct InspectArgs {
    /// The .rrd recording.
    pub recording: PathBuf,
    /// Print the report as JSON (the run summary's keys, plus `worst` and `events`).
    #[arg(long)]
    pub json: bool,
    /// Render the worst predictions (and the ego's collisions and closest
    /// calls) to PNG files in this folder.
    #[arg(long)]
    pub png: Option<PathBuf>,
}

pub fn run(args: &InspectArgs) -> anyhow::Result<()> {
    let contents = rrd_read::read_recording_with_steps(&args.recording)?;
    let report = rrd_read::inspect_contents(&contents);
    let pngs = match &args.png {
        Some(dir) => {
            let mut files = rrd_read::render_worst_pngs(&contents, &report, dir)?;
            files.extend(rrd_read::render_ego_pngs(&contents, &report, dir)?);
            files
        }
        None => Vec::new(),
    };
    if args.json {
        let json = serde_json::to_string_pretty(&report).context("the report as JSON")?;
        emit(&format!("{json}\n"))?;
    } else {
        emit(&render_report(&report))?;
    }
    for p in &pngs {
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| v.to_string())
}

fn num(v: Option<f64>, decimals: usize) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.decimals$}"))
}

fn metrics_row(label: &str, m: &KMetrics) -> String {
    format!(
        "  {label:<18} {:>6} {:>7} {:>7} {:>6} {:>7} {:>7} {:>7} {:>7} {:>6} {:>6}",
        m.count,
        num(m.min_ade_m, 3),
        num(m.min_fde_m, 3),
        num(m.miss_rate, 3),
        num(m.brier_min_fde_m, 3),
        num(m.min_de_1s_m, 3),
        num(m.min_de_2s_m, 3),
        num(m.min_de_3s_m, 3),
        num(m.hor_pct, 1),
        num(m.sor_pct, 1),
    )
}

fn metrics_table(
    s: &mut String,
    title: &str,
    overall: &MetricsSummary,
    by_behaviour: &std::collections::BTreeMap<String, MetricsSummary>,
) {
    out!(s, "{title}");
    out!(
        s,
        "  {:<18} {:>6} {:>7} {:>7} {:>6} {:>7} {:>7} {:>7} {:>7} {:>6} {:>6}",
        "",
        "count",
        "minADE",
        "minFDE",
        "miss",
        "brier",
        "DE@1s",
        "DE@2s",
        "DE@3s",
        "HOR%",
        "SOR%"
    );
    out!(s, "{}", metrics_row("all K=1", &overall.k1));
    out!(s, "{}", metrics_row("all K=6", &overall.k6));
    for (b, m) in by_behaviour {
        out!(s, "{}", metrics_row(&format!("{b} K=1"), &m.k1));
        out!(s, "{}", metrics_row(&format!("{b} K=6"), &m.k6));
    }
}

/// The ego's summary, its collisions and its closest calls.
fn ego_section(s: &mut String, e: &destine_sim::ego::controller::EgoReport) {
    let o = &e.overall;
    out!(
        s,
        "ego ({}, planner {})  {} episodes, {:.0} m driven, {} routes completed, {} red lights run",
        e.select,
        e.planner,
        o.episodes,
        o.progress_m,
        o.routes_completed,
        o.red_light_violations
    );
    out!(
        s,
        "  min TTC {} s, {:.1} s under 1.5 s, {} hard brakes, max jerk {:.1} m/s3",
        num(o.min_ttc_s, 2),
        o.ttc_below_1_5s_s,
        o.hard_brakes,
        o.max_jerk_mps3
    );
    out!(
        s,
        "  collisions {} ({:.2} per km){}",
        o.collisions.len(),
        o.collisions_per_km,
        if o.unreported_overlaps > 0 {
            format!(
                "; {} steps of footprint overlap SUMO did not report",
                o.unreported_overlaps
            )
        } else {
            String::new()
        }
    );
    for c in &o.collisions {
        out!(
            s,
            "    {:>8.1} s  step {:>6}  {} with {}  at fault: {}  footprints {}",
            c.time_s,
            c.step,
            c.ego,
            c.other,
            c.at_fault,
            if c.footprints_overlap {
                "overlap"
            } else {
                "apart"
            }
        );
    }
    out!(s, "  closest calls (smallest time to collision)");
    for c in &o.closest_calls {
        out!(
            s,
            "    {:>8.1} s  step {:>6}  {} and {}  TTC {:.2} s",
            c.time_s,
            c.step,
            c.ego,
            c.other,
            c.ttc_s
        );
    }
}

fn render_report(r: &InspectReport) -> String {
    let mut s = String::new();
    let s = &mut s;
    out!(s, "recording   {}", r.file);
    out!(
        s,
        "scenario    {}   seed {}   predictor {}",
        opt(r.scenario.as_deref()),
        opt(r.seed),
        opt(r.predictor.as_deref())
    );
    let range = r.sim_time_range_s.map_or_else(
        || "-".to_owned(),
        |t| format!("{:.1} .. {:.1} s", t.min, t.max),
    );
    out!(
        s,
        "duration    {:.1} s simulated ({range}), {} steps, wall {}",
        r.sim_time_s,
        r.steps,
        r.wall_s
            .map_or_else(|| "-".to_owned(), |w| format!("{w:.1} s"))
    );
    out!(
        s,
        "agents      {} seen, {} predictions scored{}",
        r.agents_seen,
        r.scored,
        if r.unreadable_scores > 0 {
            format!(" ({} unreadable score rows skipped)", r.unreadable_scores)
        } else {
            String::new()
        }
    );
    out!(
        s,
        "complete    {}{}",
        if r.complete { "yes" } else { "no" },
        if r.truncated {
            "  (the file is truncated: read as far as it is whole)"
        } else {
            ""
        }
    );
    s.push('\n');
    metrics_table(
        s,
        "metrics (recomputed from the recording's scores)",
        &r.metrics,
        &r.by_behaviour,
    );
    if !r.by_class.is_empty() {
        out!(s, "  by class:");
        for (class, m) in &r.by_class {
            out!(s, "{}", metrics_row(&format!("{class} K=1"), &m.k1));
            out!(s, "{}", metrics_row(&format!("{class} K=6"), &m.k6));
        }
    }
    match (&r.recorded_summary, r.summary_check.matches) {
        (Some(summary), Some(matches)) => {
            s.push('\n');
            let metrics: Option<MetricsSummary> = summary
                .get("metrics")
                .and_then(|m| serde_json::from_value(m.clone()).ok());
            let by: Option<std::collections::BTreeMap<String, MetricsSummary>> = summary
                .get("by_behaviour")
                .and_then(|m| serde_json::from_value(m.clone()).ok());
            match metrics {
                Some(m) => metrics_table(
                    s,
                    "metrics (as the run wrote them into `summary`)",
                    &m,
                    &by.unwrap_or_default(),
                ),
                None => out!(s, "summary (unreadable metrics): {summary}"),
            }
            // Not recomputed: the score rows do not say what the agent did.
            let by_type: Option<std::collections::BTreeMap<String, MetricsSummary>> = summary
                .get("by_trajectory_type")
                .and_then(|m| serde_json::from_value(m.clone()).ok());
            if let Some(by_type) = by_type.filter(|b| !b.is_empty()) {
                out!(s, "  by trajectory type (as the run wrote them):");
                for (kind, m) in &by_type {
                    out!(s, "{}", metrics_row(&format!("{kind} K=1"), &m.k1));
                    out!(s, "{}", metrics_row(&format!("{kind} K=6"), &m.k6));
                }
            }
            if matches {
                out!(s, "  -> the recomputed metrics match the summary");
            } else {
                out!(
                    s,
                    "  -> MISMATCH between the recording's scores and its summary:"
                );
                for m in &r.summary_check.mismatches {
                    out!(s, "     {m}  (summary vs recomputed)");
                }
            }
        }
        _ => out!(
            s,
            "\n(no `summary` in the recording: the run did not finish)"
        ),
    }
    s.push('\n');
    out!(s, "worst {} predictions by K=6 minFDE", r.worst.len());
    out!(
        s,
        "  {:>3} {:<20} {:>8} {:>6} {:<12} {:>9} {:>9} {:>9} {:>6}",
        "#",
        "agent",
        "made_s",
        "step",
        "behaviour",
        "minFDE@6",
        "minADE@6",
        "minFDE@1",
        "p_best"
    );
    for (i, w) in r.worst.iter().enumerate() {
        out!(
            s,
            "  {:>3} {:<20} {:>8.1} {:>6} {:<12} {:>9.3} {:>9} {:>9} {:>6}",
            i + 1,
            w.agent,
            w.made_time_s,
            w.made_step,
            w.behaviour,
            w.k6_min_fde_m,
            num(w.k6_min_ade_m, 3),
            num(w.k1_min_fde_m, 3),
            num(w.k6_p_best, 2),
        );
    }
    if let Some(ego) = &r.ego {
        s.push('\n');
        ego_section(s, ego);
    }
    s.push('\n');
    out!(s, "events ({})", r.events.len());
    for e in &r.events {
        out!(
            s,
            "  {:>8} {:<5} {}",
            e.sim_time_s
                .map_or_else(|| "-".to_owned(), |t| format!("{t:.1} s")),
            e.level,
            e.text
        );
    }
    std::mem::take(s)
}
