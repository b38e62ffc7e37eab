//! `destine bench`: speed measurements, side by side in one run.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context};
use destine_sim::scenario::Scenario;
use destine_sim::sumo::{find_sumo, venv_python, SumoOptions};
use serde_json::{json, Value};

use crate::SumoArgs;

#[derive(Debug, clap::Subcommand)]
pub enum BenchCommand {
    /// Stepping speed: plain sumo, destine's libsumo backend and TCP client,
    /// SUMO's Python traci (every vehicle's state read every step).
    Sumo {
        /// A scenario.toml or a .sumocfg.
        #[arg(default_value = "scenarios/grid4/scenario.toml")]
        scenario: PathBuf,
        /// Steps to run for each client.
        #[arg(long, default_value_t = 3000)]
        steps: u64,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        sumo: SumoArgs,
    },
    /// DESTINE prediction time per scene, both presets, 8..256 agents.
    Predictor {
        /// Presets to time.
        #[arg(long, value_delimiter = ',', default_value = "cpu,paper")]
        preset: Vec<String>,
        /// Agent counts.
        #[arg(long, value_delimiter = ',', default_value = "8,32,64,128,256")]
        agents: Vec<usize>,
        /// Timed runs per point (the median is reported).
        #[arg(long, default_value_t = 5)]
        runs: usize,
        /// Leave out the training-throughput rows.
        #[arg(long)]
        no_train: bool,
        #[arg(long)]
        json: bool,
    },
    /// One transformer block (batch 64, seq 30, width 128, 8 heads, FFN 512)
    /// in candle and, side by side, in PyTorch: forward and training step.
    Block {
        /// Timed runs (the median is reported).
        #[arg(long, default_value_t = 20)]
        runs: usize,
        /// A Python with torch for the PyTorch side (skipped, and said so,
        /// when it has none). Threads on both sides: RAYON_NUM_THREADS.
        #[arg(long, default_value = ".venv/bin/python")]
        torch_python: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Matrix-product rate of candle on this machine, for shapes of the model
    /// (the floor against which the predictor's FLOP counts are read).
    Matmul {
        /// Shapes `MxKxN`.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "2048x2048x2048,1344x128x512,25600x128x128"
        )]
        shapes: Vec<String>,
        /// Timed runs per shape (the median is reported).
        #[arg(long, default_value_t = 10)]
        runs: usize,
        #[arg(long)]
        json: bool,
    },
    /// Closed-loop real-time factor and time per stage (sumo, observe,
    /// features, predict, score, record) for each predictor on each backend,
    /// recording on.
    Loop {
        #[arg(default_value = "scenarios/grid4/scenario.toml")]
        scenario: PathBuf,
        /// Predictors to compare, side by side.
        #[arg(long, value_delimiter = ',', default_value = "none,cv,destine")]
        predictor: Vec<String>,
        /// Backends to compare (`--backend` is not used here).
        #[arg(long, value_delimiter = ',', default_value = "libsumo,traci")]
        backends: Vec<destine_sim::backend::BackendKind>,
        /// Do not record (the record stage is then 0).
        #[arg(long)]
        no_record: bool,
        /// Untimed seconds first, from the configuration's begin time (the
        /// network fills up).
        #[arg(long, default_value_t = 90.0)]
        warmup_s: f64,
        /// Timed simulated seconds.
        #[arg(long, default_value_t = 30.0)]
        seconds: f64,
        #[arg(long)]
        weights: Option<PathBuf>,
        /// DESTINE's lane-snap offsets to compare, metres (0: off); each
        /// DESTINE predictor runs once per value, named `NAME@snap=M`.
        /// Default: the default offset only.
        #[arg(long, value_delimiter = ',', value_name = "M")]
        lane_snap_m: Vec<f64>,
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        sumo: SumoArgs,
    },
}

/// A one-line description of this machine: CPU model and core count.
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!("{cpu}, {cores} cores")
}

pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Sumo {
            scenario,
            steps,
            json,
            sumo,
        } => {
            let rows = bench_sumo(&scenario, steps, &sumo)?;
            print_rows(
                &rows,
                json,
                &["client", "wall_s", "steps_per_s", "vehicle_steps_per_s"],
            );
            Ok(())
        }
        BenchCommand::Predictor {
            preset,
            agents,
            runs,
            no_train,
            json,
        } => {
            let mut rows = Vec::new();
            for p in &preset {
                for &n in &agents {
                    let (ms, flops) = destine_predictor::model::bench_predict(p, n, runs)?;
                    let gflop = flops as f64 * 1e-9;
                    rows.push(json!({
                        "preset": p,
                        "agents": n,
                        "ms_per_scene": ms,
                        "matmul_gflop": gflop,
                        "gflops": gflop / ms * 1e3,
                    }));
                    if !json {
                        eprintln!("{p} {n} agents: {ms:.2} ms, {gflop:.3} GFLOP");
                    }
                }
            }
            // Training throughput: batches of 8 scenes of 16 agents.
            for p in preset.iter().filter(|_| !no_train) {
                let sps = destine_predictor::train::bench_train(p, 8, 16, runs.max(2))?;
                rows.push(json!({"preset": p, "agents": 16, "train_samples_per_s": sps}));
            }
            print_rows(
                &rows,
                json,
                &[
                    "preset",
                    "agents",
                    "ms_per_scene",
                    "matmul_gflop",
                    "gflops",
                    "train_samples_per_s",
                ],
            );
            Ok(())
        }
        BenchCommand::Matmul { shapes, runs, json } => {
            let mut rows = Vec::new();
            for shape in &shapes {
                let dims: Vec<usize> = shape
                    .split('x')
                    .map(str::parse)
                    .collect::<Result<_, _>>()
                    .ok()
                    .filter(|d: &Vec<usize>| d.len() == 3 && d.iter().all(|&v| v > 0))
                    .with_context(|| format!("--shapes: {shape:?} is not MxKxN"))?;
                let ms =
                    destine_predictor::block_bench::bench_matmul(dims[0], dims[1], dims[2], runs)?;
                let gflop = 2.0 * (dims[0] * dims[1] * dims[2]) as f64 * 1e-9;
                rows.push(json!({"shape": shape, "ms": ms, "gflops": gflop / ms * 1e3}));
            }
            print_rows(&rows, json, &["shape", "ms", "gflops"]);
            Ok(())
        }
        BenchCommand::Block {
            runs,
            torch_python,
            json,
        } => {
            let rows = bench_block(runs, &torch_python)?;
            print_rows(
                &rows,
                json,
                &[
                    "impl",
                    "forward_ms",
                    "train_step_ms",
                    "forward_gflops",
                    "train_gflops",
                ],
            );
            Ok(())
        }
        BenchCommand::Loop {
            scenario,
            predictor,
            backends,
            no_record,
            warmup_s,
            seconds,
            weights,
            lane_snap_m,
            json,
            sumo,
        } => {
            let dir = tempfile::tempdir().context("a folder for the recordings")?;
            let mut rows = Vec::new();
            // (predictor, its name in the table, its lane-snap offset)
            let mut runs: Vec<(&str, String, Option<f64>)> = Vec::new();
            for name in &predictor {
                if lane_snap_m.is_empty() || !crate::predictors::is_destine(name) {
                    runs.push((name, name.clone(), None));
                } else {
                    runs.extend(
                        lane_snap_m
                            .iter()
                            .map(|&m| (name.as_str(), format!("{name}@snap={m}"), Some(m))),
                    );
                }
            }
            for (predictor, name, snap) in &runs {
                let p = crate::predictors::make(predictor, weights.as_deref(), *snap)?;
                for &backend in &backends {
                    let record = (!no_record).then(|| {
                        dir.path().join(format!(
                            "{}_{}.rrd",
                            crate::suite::file_safe(name),
                            backend.name()
                        ))
                    });
                    let args = SumoArgs {
                        backend,
                        ..sumo.clone()
                    };
                    let b = bench_loop(&scenario, p.as_deref(), warmup_s, seconds, &args, record)?;
                    let mut row = b.row();
                    row["predictor"] = json!(name);
                    row["backend"] = json!(backend.name());
                    if !json {
                        eprintln!("{name} on {}: {:.1}x real time", backend.name(), b.rtf);
                    }
                    rows.push(row);
                }
            }
            print_rows(
                &rows,
                json,
                &[
                    "predictor",
                    "backend",
                    "real_time_factor",
                    "mean_agents",
                    "sumo_ms",
                    "observe_ms",
                    "features_ms",
                    "predict_ms",
                    "score_ms",
                    "ego_ms",
                    "record_ms",
                    "other_ms",
                    "mb_per_sim_s",
                ],
            );
            Ok(())
        }
    }
}

/// The block in candle, then in PyTorch through `bench/torch_block.py`.
/// GFLOP/s count the forward's multiply-adds, and 3x that for a training step.
fn bench_block(runs: usize, torch_python: &Path) -> anyhow::Result<Vec<Value>> {
    use destine_predictor::block_bench::{bench_block, BlockShape};
    let shape = BlockShape::default();
    let threads: usize = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let flops = shape.forward_flops();
    let row = |name: String, fwd_ms: f64, train_ms: f64| {
        json!({
            "impl": name,
            "forward_ms": fwd_ms,
            "train_step_ms": train_ms,
            "forward_gflops": flops / fwd_ms * 1e-6,
            "train_gflops": 3.0 * flops / train_ms * 1e-6,
        })
    };
    eprintln!("{}; {threads} thread(s)", machine());
    let (fwd, train) = bench_block(shape, runs)?;
    let mut rows = vec![row(format!("candle {threads}t"), fwd, train)];
    let out = Command::new(torch_python)
        .arg("bench/torch_block.py")
        .args(
            [
                shape.batch,
                shape.seq,
                shape.dim,
                shape.heads,
                shape.ffn_dim,
                runs,
                threads,
            ]
            .map(|v| v.to_string()),
        )
        .output();
    match out {
        Ok(o) if o.status.success() => {
            let v: Value =
                serde_json::from_slice(&o.stdout).context("bench/torch_block.py output")?;
            let name = format!("torch {} {threads}t", v["torch"].as_str().unwrap_or("?"));
            let f = v["forward_ms"].as_f64().unwrap_or(f64::NAN);
            let t = v["train_step_ms"].as_f64().unwrap_or(f64::NAN);
            rows.push(row(name, f, t));
        }
        Ok(o) => eprintln!(
            "PyTorch side skipped: {} failed: {}",
            torch_python.display(),
            String::from_utf8_lossy(&o.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ),
        Err(e) => eprintln!("PyTorch side skipped: {}: {e}", torch_python.display()),
    }
    Ok(rows)
}

fn print_rows(rows: &[Value], as_json: bool, columns: &[&str]) {
    if as_json {
        println!("{}", json!({"machine": machine(), "rows": rows}));
        return;
    }
    println!("machine: {}", machine());
    println!("{}", columns.join(" | "));
    for r in rows {
        let cells: Vec<String> = columns
            .iter()
            .map(|c| match &r[*c] {
                Value::Number(n) => n.as_f64().map_or_else(
                    || n.to_string(),
                    |f| {
                        if f.abs() < 10.0 {
                            format!("{f:.3}")
                        } else {
                            format!("{f:.1}")
                        }
                    },
                ),
                Value::String(s) => s.clone(),
                Value::Null => "-".into(),
                other => other.to_string(),
            })
            .collect();
        println!("{}", cells.join(" | "));
    }
}

fn row(client: &str, steps: u64, vehicle_steps: u64, wall_s: f64) -> Value {
    json!({
        "client": client,
        "steps": steps,
        "vehicle_steps": vehicle_steps,
        "wall_s": wall_s,
        "steps_per_s": steps as f64 / wall_s,
        "vehicle_steps_per_s": vehicle_steps as f64 / wall_s,
    })
}

fn bench_sumo(scenario: &Path, steps: u64, args: &SumoArgs) -> anyhow::Result<Vec<Value>> {
    let scenario = Scenario::load(scenario)?;
    let install = find_sumo(args.sumo.as_deref())?;
    let cfg = &scenario.sumocfg;
    let seed = args.seed.to_string();

    // destine on each backend, every vehicle's state read each step (TCP:
    // subscriptions following every vehicle): wall seconds, vehicle-steps.
    let time_backend = |kind| -> anyhow::Result<(f64, u64)> {
        let mut sim =
            destine_sim::backend::launch(kind, &install, &SumoOptions::new(cfg, args.seed))?;
        let t0 = Instant::now();
        let mut vehicle_steps = 0u64;
        for _ in 0..steps {
            vehicle_steps += sim.step()?.vehicles.len() as u64;
        }
        let wall_s = t0.elapsed().as_secs_f64();
        sim.close()?;
        Ok((wall_s, vehicle_steps))
    };
    let (destine_s, vehicle_steps) = time_backend(destine_sim::backend::BackendKind::Traci)?;
    let (libsumo_s, lib_vehicle_steps) = time_backend(destine_sim::backend::BackendKind::Libsumo)?;

    // Plain sumo, no client: the limit (the same steps from <begin>).
    let end_s = scenario.run_window(steps as f64 * 0.1)?.end_s;
    let t0 = Instant::now();
    let status = Command::new(&install.binary)
        .args(["-c"])
        .arg(cfg)
        .args([
            "--step-length",
            "0.1",
            "--seed",
            &seed,
            "--no-step-log",
            "true",
        ])
        .args(["--end", &end_s.to_string()])
        .envs(install.home.iter().map(|h| ("SUMO_HOME", h)))
        .output()
        .with_context(|| format!("running {}", install.binary.display()))?;
    let plain_s = t0.elapsed().as_secs_f64();
    if !status.status.success() {
        bail!(
            "plain sumo failed: {}",
            String::from_utf8_lossy(&status.stderr)
        );
    }

    let mut rows = vec![
        row("plain_sumo", steps, vehicle_steps, plain_s),
        row("destine_libsumo", steps, lib_vehicle_steps, libsumo_s),
        row("destine_traci", steps, vehicle_steps, destine_s),
    ];

    // SUMO's own Python client doing the same.
    let python = venv_python().context("no project .venv with Python; run `make setup`")?;
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/traci_client.py");
    let out = Command::new(&python)
        .arg(&script)
        .args(["bench"])
        .arg(&install.binary)
        .arg(cfg)
        .args([&seed, &steps.to_string()])
        .envs(install.home.iter().map(|h| ("SUMO_HOME", h)))
        .output()
        .with_context(|| format!("running {}", python.display()))?;
    if !out.status.success() {
        bail!(
            "python traci failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // traci.start prints its own chatter first; the result is the last line.
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().unwrap_or_default();
    let v: Value = serde_json::from_str(last)
        .with_context(|| format!("python traci printed {last:?}, not a JSON result"))?;
    let py_steps = v["steps"].as_u64().unwrap_or(0);
    let py_vs = v["vehicle_steps"].as_u64().unwrap_or(0);
    let py_s = v["wall_s"].as_f64().unwrap_or(f64::NAN);
    rows.push(row("python_traci", py_steps, py_vs, py_s));
    Ok(rows)
}

/// What one timed loop measured.
struct LoopBench {
    /// Simulated seconds per wall second.
    rtf: f64,
    mean_agents: f64,
    wall_s: f64,
    times: destine_sim::driver::StageTimes,
    /// Recording size per simulated second (timed part and warm-up), MB.
    mb_per_sim_s: Option<f64>,
}

impl LoopBench {
    /// The row: real-time factor, agents, ms per step of each stage.
    fn row(&self) -> Value {
        let t = &self.times;
        let per_step = |s: f64| s * 1e3 / t.steps.max(1) as f64;
        let staged =
            t.sumo_s + t.observe_s + t.features_s + t.predict_s + t.score_s + t.ego_s + t.record_s;
        json!({
            "real_time_factor": self.rtf,
            "mean_agents": self.mean_agents,
            "steps": t.steps,
            "sumo_ms": per_step(t.sumo_s),
            "observe_ms": per_step(t.observe_s),
            "features_ms": per_step(t.features_s),
            "predict_ms": per_step(t.predict_s),
            "score_ms": per_step(t.score_s),
            "ego_ms": per_step(t.ego_s),
            "record_ms": per_step(t.record_s),
            "other_ms": per_step((self.wall_s - staged).max(0.0)),
            "mb_per_sim_s": self.mb_per_sim_s,
        })
    }
}

/// The loop over `seconds` after `warmup_s` from the configuration's begin
/// time (untimed, no predictions), recording to `record` when given.
fn bench_loop(
    scenario: &Path,
    predictor: Option<&dyn destine_predictor::Predictor>,
    warmup_s: f64,
    seconds: f64,
    args: &SumoArgs,
    record: Option<PathBuf>,
) -> anyhow::Result<LoopBench> {
    use destine_sim::driver::{Driver, DriverOptions};
    let scenario = Scenario::load(scenario)?;
    let window = scenario.run_window(warmup_s + seconds)?;
    let install = find_sumo(args.sumo.as_deref())?;
    let map = destine_sim::net::RoadMap::from_file(scenario.net_file()?)?;
    let sumo = destine_sim::backend::launch(
        args.backend,
        &install,
        &SumoOptions::new(&scenario.sumocfg, args.seed),
    )?;
    let warmup_end_s = window.begin_s + warmup_s;
    let opts = DriverOptions {
        warmup_s: warmup_end_s,
        ..DriverOptions::default()
    };
    let recorder = match &record {
        Some(p) => Some(destine_sim::record::Recorder::create(p, &scenario.name)?),
        None => None,
    };
    let mut driver = Driver::new(
        sumo,
        map,
        predictor,
        recorder,
        opts,
        &scenario.name,
        args.seed,
    )?;
    while driver.time_s() + 1e-9 < warmup_end_s {
        driver.step()?;
    }
    driver.reset_stage_times();
    let steps = (seconds / destine_predictor::DT_S).round() as u64;
    let t0 = Instant::now();
    let mut agents = 0usize;
    for _ in 0..steps {
        agents += driver.step()?.agents;
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let times = driver.stage_times();
    let (_, closed) = driver.finish(None);
    closed?;
    let mb_per_sim_s = record
        .as_ref()
        .and_then(|p| std::fs::metadata(p).ok())
        .map(|m| m.len() as f64 / 1e6 / (warmup_s + seconds));
    Ok(LoopBench {
        rtf: seconds / wall_s,
        mean_agents: agents as f64 / steps.max(1) as f64,
        wall_s,
        times,
        mb_per_sim_s,
    })
}
