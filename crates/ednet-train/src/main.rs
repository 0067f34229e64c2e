//! `ednet-train --config FILE [--out RUN_DIR] [--resume RUN_DIR] [--init WEIGHTS]
//! [--set section.key=value]... [--backend B] [--threads N] [--progress auto|bar|plain|quiet]`

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use clap::Parser;
use ednet_backend::cli::BackendArgs;
use ednet_backend::cpu::configure_cpu_threads;
use ednet_eval::metrics::Metrics;
use ednet_train::config::TrainConfig;
use ednet_train::progress::ProgressMode;
use ednet_train::run::{Ending, RunOptions, resume_config, resume_config_matching, train};

/// Train EDNet. The run directory receives config.toml (resolved), metrics.jsonl,
/// curves.svg and checkpoints/{latest,best,epoch-NNNN}.
#[derive(Parser)]
#[command(name = "ednet-train", version)]
struct Args {
    /// Training configuration (TOML), e.g. configs/sceneflow.toml or configs/smoke.toml.
    #[arg(long, required_unless_present = "resume")]
    config: Option<PathBuf>,
    /// Run directory (default: train.out_dir, else runs/<config name>).
    #[arg(long, conflicts_with = "resume")]
    out: Option<PathBuf>,
    /// Continue the run in this directory from its latest checkpoint, with its recorded
    /// config (plus any --set, e.g. --set train.epochs=80). With --config, that file must
    /// resolve to the recorded config (an error lists the keys that differ).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Start from these weights (a checkpoint directory of ours, .safetensors or a PyTorch
    /// .pth state dict); the optimiser starts fresh.
    #[arg(long, conflicts_with = "resume")]
    init: Option<PathBuf>,
    /// Override a config key, e.g. --set train.epochs=2 (repeatable).
    #[arg(long = "set")]
    overrides: Vec<String>,
    /// Backend and CPU threads (override train.backend and train.threads).
    #[command(flatten)]
    run_on: BackendArgs,
    /// Progress display: a bar on terminals, plain lines in logs.
    #[arg(long, value_enum, default_value = "auto")]
    progress: ProgressMode,
    /// Same as --progress quiet.
    #[arg(long)]
    quiet: bool,
}

fn main() -> ExitCode {
    ednet_backend::cli::main_of("ednet-train", || run(Args::parse()))
}

/// The first Ctrl-C (or SIGTERM) asks the loop to checkpoint and stop after the current
/// step; a second one exits at once (checkpoints are atomic, so nothing is corrupted).
fn stop_flag() -> Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    let handler_flag = flag.clone();
    ctrlc::set_handler(move || {
        if handler_flag.swap(true, Ordering::SeqCst) {
            eprintln!("ednet-train: interrupted again, exiting without a new checkpoint");
            std::process::exit(130);
        }
        eprintln!("ednet-train: interrupt: saving a checkpoint after the current step ...");
    })
    .context("installing the Ctrl-C handler")?;
    Ok(flag)
}

fn run(args: Args) -> Result<ExitCode> {
    let (mut config, run_dir) = match (&args.resume, &args.config) {
        (Some(dir), None) => (resume_config(dir, &args.overrides)?, dir.clone()),
        (Some(dir), Some(path)) => (
            resume_config_matching(dir, path, &args.overrides)?,
            dir.clone(),
        ),
        (None, Some(path)) => {
            let config = TrainConfig::load(path, &args.overrides)?;
            let name = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "run".into());
            let dir = args
                .out
                .clone()
                .or_else(|| config.train.out_dir.clone())
                .unwrap_or_else(|| PathBuf::from("runs").join(name));
            (config, dir)
        }
        (None, None) => bail!("--config FILE or --resume RUN_DIR is required"),
    };
    // --backend and --threads replace the config's values (on both sides of a
    // --config/--resume comparison alike, so they are applied to its result).
    config.train.backend = args.run_on.backend_or(config.train.backend);
    config.train.threads = args.run_on.threads_or(config.train.threads);
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("with --backend / --threads: {e}"))?;
    configure_cpu_threads(config.train.threads).context("setting up the CPU runtime")?;
    let options = RunOptions {
        progress: if args.quiet {
            ProgressMode::Quiet
        } else {
            args.progress
        },
        init: args.init,
        resume: args.resume.is_some(),
        stop: stop_flag()?,
    };
    let summary = train(&config, &run_dir, &options)?;
    let show = |m: &Option<Metrics>, f: fn(&Metrics) -> Option<f64>, unit: &str| {
        m.as_ref()
            .and_then(f)
            .map_or("-".to_string(), |v| format!("{v:.3}{unit}"))
    };
    println!(
        "{} after {} steps; run directory {}",
        match summary.ending {
            Ending::Finished => "finished",
            Ending::StepLimit => "stopped at train.max_steps",
            Ending::Interrupted => "interrupted",
        },
        summary.steps,
        summary.run_dir.display()
    );
    if summary.initial.is_some() || summary.last.is_some() {
        println!(
            "validation EPE: untrained {}, trained {}",
            show(&summary.initial, |m| m.epe, ""),
            show(&summary.last, |m| m.epe, "")
        );
        println!(
            "validation D1-all: untrained {}, trained {}",
            show(&summary.initial, |m| m.d1_all, " %"),
            show(&summary.last, |m| m.d1_all, " %")
        );
    }
    if let Some(best) = &summary.best {
        println!(
            "best {} {:.3} at epoch {} (checkpoints/best)",
            best.metric, best.value, best.epoch
        );
    }
    if summary.ending != Ending::Finished {
        println!(
            "continue with: ednet-train --resume {}",
            summary.run_dir.display()
        );
    }
    Ok(match summary.ending {
        Ending::Interrupted => ExitCode::from(130),
        _ => ExitCode::SUCCESS,
    })
}
