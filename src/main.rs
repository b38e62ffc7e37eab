//! The `destine` command line: parse arguments, call into destine-sim and
//! destine-predictor. Nothing else lives here.

mod bench;
mod child;
mod eval;
mod eval_agents;
mod harvest_cmd;
mod inspect;
mod predictors;
mod run;
mod signals;
mod suite;
mod trace;
mod train_cmd;

use std::path::PathBuf;

use clap::{Parser, Subcommand};
use destine_predictor::AgentKind;
use destine_sim::ego::controller::PlannerKind;

/// Closed-loop SUMO traffic simulation with the DESTINE trajectory predictor.
#[derive(Debug, Parser)]
#[command(name = "destine", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Options of every command that starts SUMO.
#[derive(Debug, Clone, clap::Args)]
pub struct SumoArgs {
    /// SUMO's --seed.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// The `sumo` binary (default: $SUMO_HOME, then the project .venv, then PATH).
    #[arg(long)]
    pub sumo: Option<PathBuf>,
    /// libsumo (SUMO in this process) or traci (a sumo child over TCP, for
    /// isolation).
    #[arg(long, default_value_t = destine_sim::backend::BackendKind::Libsumo)]
    pub backend: destine_sim::backend::BackendKind,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run one scenario closed-loop: predict every 100 ms, score, record.
    Run {
        /// A scenario.toml or a .sumocfg.
        scenario: PathBuf,
        /// destine, cv, ctrv, physics6, none (no predictions, for timing), or
        /// destine:PATH (DESTINE with the weights at PATH).
        #[arg(long, default_value = "destine")]
        predictor: String,
        /// DESTINE weights (.safetensors, config beside); default the shipped ones.
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Run DESTINE on random weights when it has none (marked untrained).
        #[arg(long)]
        allow_untrained: bool,
        /// DESTINE's vehicles see pedestrians as neighbours only within this
        /// many metres (overrides the weights' config; for studies of what
        /// the people nearby cost or give the vehicles' predictions).
        #[arg(long, value_name = "M")]
        pedestrian_neighbor_radius_m: Option<f64>,
        /// Snap DESTINE's vehicle modes onto lane centre lines within this
        /// many metres (0: off; default 2.5).
        #[arg(long, value_name = "M")]
        lane_snap_m: Option<f64>,
        /// Simulated seconds from the configuration's begin time (default:
        /// the scenario's duration_s, else 60).
        #[arg(long, value_parser = positive_seconds, allow_negative_numbers = true)]
        duration_s: Option<f64>,
        /// Seconds simulated before predictions start, from the begin time
        /// (default: the scenario's).
        #[arg(long, value_parser = non_negative_seconds, allow_negative_numbers = true)]
        warmup_s: Option<f64>,
        /// Predict every N steps.
        #[arg(long, default_value_t = 1, value_parser = at_least_one_u64)]
        predict_every: u64,
        /// Seconds to wait for sumo to answer a step before calling it hung.
        #[arg(long, value_parser = positive_seconds)]
        sumo_timeout_s: Option<f64>,
        /// Write a rerun recording here.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Write the summary JSON here.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// Inject behaviours: a TOML file of `[[behaviours]]` tables.
        #[arg(long)]
        behaviours: Option<PathBuf>,
        /// Drive an ego: `auto` (episodes: the next vehicle to depart after
        /// the warm-up with a route of >= 300 m) or a vehicle id. Default:
        /// the scenario's `ego`, else none.
        #[arg(long)]
        ego: Option<String>,
        /// Who drives the ego: `predictive` (speed planner reading the
        /// predictions, SUMO's checks off) or `sumo` (SUMO's driver model).
        #[arg(long, default_value = "predictive")]
        planner: PlannerKind,
        /// Leave agents of this kind (passenger, truck, bus, motorcycle,
        /// bicycle, pedestrian, other; repeatable or comma-separated) out of
        /// the predictor's scene: SUMO still simulates them, nobody predicts
        /// or scores them, and the others are predicted without them.
        #[arg(long, value_delimiter = ',', value_parser = agent_kind)]
        hide: Vec<AgentKind>,
        #[command(flatten)]
        sumo: SumoArgs,
    },
    /// Run every scenario x seed (x predictor) of a suite.
    Suite {
        /// The suite TOML (scenarios/suites/*.toml).
        suite: PathBuf,
        /// Where recordings and summaries go.
        #[arg(long, default_value = "recordings")]
        out: PathBuf,
        /// One or more predictors (comma-separated or repeated): destine, cv,
        /// ctrv, physics6, none, or destine:PATH for DESTINE weights at PATH
        /// (an ablation variant; named destine:<file stem> in the tables).
        #[arg(long, value_delimiter = ',', default_value = "destine")]
        predictor: Vec<String>,
        /// DESTINE weights for `destine` (config beside); default the shipped ones.
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Run DESTINE on random weights when it has none (marked untrained).
        #[arg(long)]
        allow_untrained: bool,
        /// Snap DESTINE's vehicle modes onto lane centre lines within this
        /// many metres (0: off; default 2.5).
        #[arg(long, value_name = "M")]
        lane_snap_m: Option<f64>,
        /// Runs at once (one sumo each).
        #[arg(long, default_value_t = 1, value_parser = at_least_one_usize)]
        jobs: usize,
        /// Run only shard I of N (0-based), e.g. from a Slurm array index.
        #[arg(long)]
        shard: Option<String>,
        /// Predict every N steps.
        #[arg(long, default_value_t = 1, value_parser = at_least_one_u64)]
        predict_every: u64,
        /// Do not write .rrd recordings (summaries only).
        #[arg(long)]
        no_record: bool,
        /// libsumo (default; with --jobs N each run in a child process) or traci.
        #[arg(long)]
        backend: Option<destine_sim::backend::BackendKind>,
        /// The `sumo` binary.
        #[arg(long)]
        sumo: Option<PathBuf>,
        /// The ego of every run (`auto` or a vehicle id); default the
        /// run's, scenario's or suite's `ego`.
        #[arg(long)]
        ego: Option<String>,
        /// The ego's planners (comma-separated: sumo, predictive); every run
        /// runs with each. Default: the suite's `planners`, else predictive.
        #[arg(long, value_delimiter = ',')]
        planner: Vec<PlannerKind>,
    },
    /// One run of a suite in this process: the child side of `suite --jobs N`
    /// with libsumo (one simulation per process).
    #[command(hide = true)]
    SuiteJob {
        suite: PathBuf,
        #[arg(long)]
        run_index: usize,
        #[arg(long)]
        predictor: String,
        #[arg(long)]
        weights: Option<PathBuf>,
        #[arg(long)]
        allow_untrained: bool,
        #[arg(long)]
        lane_snap_m: Option<f64>,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1, value_parser = at_least_one_u64)]
        predict_every: u64,
        #[arg(long)]
        no_record: bool,
        #[arg(long)]
        sumo: Option<PathBuf>,
        #[arg(long)]
        ego: Option<String>,
        #[arg(long)]
        planner: Option<PlannerKind>,
        /// Where the run's suite entry (JSON) goes.
        #[arg(long)]
        result: PathBuf,
    },
    /// Merge suite shard results (suite_*_shard_*.json) into one. Refuses
    /// files of different suites or shard counts, and missing shards.
    Merge {
        files: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// Write a merge with shards missing or runs failed, marked
        /// `complete: false` with what is missing listed.
        #[arg(long)]
        allow_partial: bool,
    },
    /// Train DESTINE on AV2-layout folders (checkpoints, resume, curves).
    Train(train_cmd::TrainArgs),
    /// Average weights made under one config, parameter by parameter (a
    /// model soup of fine-tunes of one start), into a new weights file.
    Average {
        /// Two or more .safetensors weights files (configs beside or inside).
        #[arg(required = true, num_args = 2..)]
        weights: Vec<PathBuf>,
        /// The averaged weights (its config.json is written beside it).
        #[arg(long)]
        out: PathBuf,
    },
    /// Write the raw observed vehicle states of a scenario to CSV (debugging).
    Trace {
        /// A scenario.toml or a .sumocfg.
        scenario: PathBuf,
        /// Simulation steps (0.1 s each).
        #[arg(long)]
        steps: u64,
        /// The CSV to write.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        sumo: SumoArgs,
    },
    /// Harvest a suite's SUMO runs into an Argoverse 2 dataset.
    Harvest(harvest_cmd::HarvestArgs),
    /// One run of a harvest in this process: the child side of `harvest
    /// --jobs N` with libsumo (one simulation per process).
    #[command(hide = true)]
    HarvestJob(harvest_cmd::HarvestJobArgs),
    /// Review a recording headlessly: summary, worst predictions, events.
    Inspect(inspect::InspectArgs),
    /// Score a predictor (or external predictions) on AV2 scenario folders.
    Eval(eval::EvalArgs),
    /// Measure speed.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
}

/// candle allocates a fresh buffer for every op; glibc's allocator returns
/// large ones to the kernel and page-faults them back in (~15% of a training
/// step, ~40% of the paper preset's). mimalloc, told never to purge, keeps them.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `mi_option_purge_delay` in mimalloc's `mimalloc.h`, v2 and v3 (libmimalloc-sys
/// does not name it): milliseconds before freed memory is purged, -1 never.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

fn keep_freed_memory() {
    // An explicit MIMALLOC_PURGE_DELAY still wins.
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        // SAFETY: sets one integer option; mimalloc reads options atomically.
        #[allow(unsafe_code)]
        unsafe {
            libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1)
        };
    }
}

/// `--duration-s` and friends: a finite number of seconds > 0.
fn positive_seconds(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("{s} is not a positive, finite number of seconds")),
    }
}

/// `--hide`: an agent kind by its name.
fn agent_kind(s: &str) -> Result<AgentKind, String> {
    AgentKind::from_name(s.trim()).ok_or_else(|| {
        let names: Vec<&str> = AgentKind::ALL.iter().map(|k| k.as_str()).collect();
        format!("{s} is not an agent kind ({})", names.join(", "))
    })
}

/// `--warmup-s`: a finite number of seconds >= 0.
fn non_negative_seconds(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("{s} is not a finite number of seconds >= 0")),
    }
}

fn at_least_one_u64(s: &str) -> Result<u64, String> {
    match s.trim().parse::<u64>() {
        Ok(v) if v >= 1 => Ok(v),
        _ => Err(format!("{s} is not a whole number >= 1")),
    }
}

fn at_least_one_usize(s: &str) -> Result<usize, String> {
    at_least_one_u64(s).and_then(|v| usize::try_from(v).map_err(|e| e.to_string()))
}

fn main() -> std::process::ExitCode {
    keep_freed_memory();
    let cli = Cli::parse();
    // Only the closed-loop commands look at the flags between steps; any
    // other (train, eval, bench, ...) would swallow the first Ctrl-C, so a
    // signal ends it at once, as it would end any program.
    let stops_between_steps = matches!(
        cli.command,
        Command::Run { .. }
            | Command::Suite { .. }
            | Command::SuiteJob { .. }
            | Command::Harvest(_)
            | Command::HarvestJob(_)
    );
    if stops_between_steps {
        if let Err(e) = signals::install() {
            eprintln!("warning: no SIGINT/SIGTERM handlers ({e}): a signal ends destine at once");
        }
    }
    // Compute threads: every core, also for `--jobs N` runs at once (they
    // share the pool: sumo waits while its run's predictor computes). `bench
    // loop` 8.7-9.3x real time with 2 threads against 7.8-8.1x with 1; a
    // two-run suite with `--jobs 2` 6.0-6.4 s against 7.4-8.6 s with 1 thread.
    // An explicit RAYON_NUM_THREADS wins.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        std::env::set_var("RAYON_NUM_THREADS", cores.to_string());
    }
    match run_cli(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", run::error_text(&e));
            match signals::received() {
                // 130 for SIGINT, 143 for SIGTERM, as a shell reports them.
                Some(sig) => std::process::ExitCode::from(
                    u8::try_from(signals::exit_code_of(sig)).unwrap_or(1),
                ),
                None => std::process::ExitCode::FAILURE,
            }
        }
    }
}

fn run_cli(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run {
            scenario,
            predictor,
            weights,
            allow_untrained,
            pedestrian_neighbor_radius_m,
            lane_snap_m,
            duration_s,
            warmup_s,
            predict_every,
            sumo_timeout_s,
            record,
            summary,
            behaviours,
            ego,
            planner,
            hide,
            sumo,
        } => {
            let request = predictors::PredictorRequest {
                weights,
                allow_untrained,
                pedestrian_neighbor_radius_m,
                lane_snap_m,
            };
            request.check_against(std::slice::from_ref(&predictor))?;
            let scenario = destine_sim::scenario::Scenario::load(&scenario)?;
            let behaviours = match behaviours {
                Some(p) => run::read_schedule(&p)?,
                None => Vec::new(),
            };
            let run_ego = run::ego_config(ego.as_deref().or(scenario.ego.as_deref()), planner)?;
            let plan = run::RunPlan {
                duration_s: duration_s.or(scenario.duration_s).unwrap_or(60.0),
                warmup_s: warmup_s.unwrap_or(scenario.warmup_s),
                scenario,
                seed: sumo.seed,
                predict_every,
                record,
                summary,
                sumo: sumo.sumo,
                backend: sumo.backend,
                sumo_timeout_s,
                ego: run_ego,
                progress: true,
                behaviours,
                hidden_kinds: hide,
            };
            plan.window()?;
            let predictor = predictors::make_with(&predictor, &request)?;
            let (summary, failure) = run::run_plan(&plan, predictor.as_deref())?;
            run::print_summary_table(&[&summary]);
            match failure {
                Some(e) => {
                    Err(e.context("the run was cut short (summary written with complete: false)"))
                }
                None => Ok(()),
            }
        }
        Command::Suite {
            suite,
            out,
            predictor,
            weights,
            allow_untrained,
            lane_snap_m,
            jobs,
            shard,
            predict_every,
            no_record,
            backend,
            sumo,
            ego,
            planner,
        } => {
            let opts = suite::SuiteOptions {
                suite,
                out,
                predictors: predictor,
                request: predictors::PredictorRequest {
                    weights,
                    allow_untrained,
                    pedestrian_neighbor_radius_m: None,
                    lane_snap_m,
                },
                jobs,
                shard: shard.as_deref().map(suite::parse_shard).transpose()?,
                predict_every,
                sumo,
                backend,
                record: !no_record,
                ego,
                planners: planner,
            };
            suite::run_suite(&opts)?.print();
            Ok(())
        }
        Command::SuiteJob {
            suite,
            run_index,
            predictor,
            weights,
            allow_untrained,
            lane_snap_m,
            out,
            predict_every,
            no_record,
            sumo,
            ego,
            planner,
            result,
        } => {
            let opts = suite::SuiteOptions {
                suite,
                out,
                predictors: vec![predictor.clone()],
                request: predictors::PredictorRequest {
                    weights,
                    allow_untrained,
                    pedestrian_neighbor_radius_m: None,
                    lane_snap_m,
                },
                jobs: 1,
                shard: None,
                predict_every,
                sumo,
                backend: Some(destine_sim::backend::BackendKind::Libsumo),
                record: !no_record,
                ego,
                planners: planner.into_iter().collect(),
            };
            suite::run_suite_job(&opts, run_index, &predictor, &result)
        }
        Command::Merge {
            files,
            out,
            allow_partial,
        } => {
            suite::merge(&files, &out, allow_partial)?.print();
            Ok(())
        }
        Command::Train(args) => train_cmd::run(&args),
        Command::Average { weights, out } => train_cmd::average(&weights, &out),
        Command::Trace {
            scenario,
            steps,
            out,
            sumo,
        } => trace::run(&scenario, steps, &out, &sumo),
        Command::Harvest(args) => harvest_cmd::run(&args),
        Command::HarvestJob(args) => harvest_cmd::run_job(&args),
        Command::Inspect(args) => inspect::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Bench { what } => bench::run(what),
    }
}
