//! The `destine` command line: parse arguments, call into destine-sim and
//! destine-predictor. Nothing else lives here.

mod bench;
mod trace;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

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
}

#[derive(Debug, Subcommand)]
enum Command {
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
    /// Measure speed.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Trace {
            scenario,
            steps,
            out,
            sumo,
        } => trace::run(&scenario, steps, &out, &sumo),
        Command::Bench { what } => bench::run(what),
    }
}
