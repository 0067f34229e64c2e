//! `ednet-train --config FILE [--out RUN_DIR] [--set section.key=value]...`

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use ednet_train::config::TrainConfig;
use ednet_train::run::train;

/// Train EDNet. The run directory receives config.toml (resolved), metrics.jsonl and
/// checkpoints/latest/model.safetensors.
#[derive(Parser)]
#[command(name = "ednet-train", version)]
struct Args {
    /// Training configuration (TOML), e.g. configs/sceneflow.toml or configs/smoke.toml.
    #[arg(long)]
    config: PathBuf,
    /// Run directory (default runs/<config name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override a config key, e.g. --set train.epochs=2 (repeatable).
    #[arg(long = "set")]
    overrides: Vec<String>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ednet-train: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<()> {
    let config = TrainConfig::load(&args.config, &args.overrides)?;
    if config.train.threads > 0 {
        rayon::ThreadPoolBuilder::new()
            .num_threads(config.train.threads)
            .build_global()
            .context("thread pool")?;
    }
    let name = args
        .config
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into());
    let run_dir = args.out.unwrap_or_else(|| PathBuf::from("runs").join(name));
    let quiet = args.quiet || !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let summary = train(&config, &run_dir, quiet)?;
    let epe = |m: &Option<ednet_eval::metrics::Metrics>| {
        m.and_then(|m| m.epe)
            .map_or("-".to_string(), |e| format!("{e:.3}"))
    };
    let d1 = |m: &Option<ednet_eval::metrics::Metrics>| {
        m.and_then(|m| m.d1_all)
            .map_or("-".to_string(), |e| format!("{e:.2} %"))
    };
    println!(
        "trained {} steps; run directory {}",
        summary.steps,
        summary.run_dir.display()
    );
    println!(
        "validation EPE: untrained {}, trained {}",
        epe(&summary.initial),
        epe(&summary.last)
    );
    println!(
        "validation D1-all: untrained {}, trained {}",
        d1(&summary.initial),
        d1(&summary.last)
    );
    Ok(())
}
