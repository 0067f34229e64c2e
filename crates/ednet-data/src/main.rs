//! `ednet-data`: generate synthetic datasets, verify dataset trees, and inspect disparity
//! files. A thin layer over the `ednet_data` library.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use ednet_cli::ThreadArgs;

use ednet_data::augment::StereoViews;
use ednet_data::augment::config::{AugmentSection, Preset, TrainingView};
use ednet_data::augment::grid::draw_grid;
use ednet_data::augment::ops::{FORMS, parse_ops};
use ednet_data::check::{SplitReport, check_samples, file_stats};
use ednet_data::dataset::{DatasetSpec, KittiGroundTruth, Pass, Split};
use ednet_data::disparity::{read_disparity, write_disparity};
use ednet_data::fs::write_output;
use ednet_data::image_io::{read_rgb, write_rgb_png};
use ednet_data::synth_tree::{SynthLayout, SynthRequest, write_tree};
use ednet_data::{GroundTruthDensity, StereoSample};

/// Stereo dataset tools for EDNet.
#[derive(Parser)]
#[command(name = "ednet-data", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum CheckLayout {
    Sceneflow,
    Kitti2012,
    Kitti2015,
    Middlebury,
    Eth3d,
    List,
}

#[derive(Subcommand)]
enum Command {
    /// Render a synthetic stereo dataset with exact ground truth, in the exact layout of
    /// Scene Flow or KITTI. The same arguments always write the same bytes.
    Synth {
        /// Dataset layout to write.
        #[arg(long, value_enum)]
        layout: SynthLayout,
        /// Output root (created if needed).
        #[arg(long)]
        out: PathBuf,
        /// Number of pairs (Scene Flow: one in five goes to TEST; KITTI: this many
        /// training and this many test pairs).
        #[arg(long, default_value_t = 10)]
        pairs: usize,
        /// Image height.
        #[arg(long, default_value_t = 540)]
        height: usize,
        /// Image width.
        #[arg(long, default_value_t = 960)]
        width: usize,
        /// Random seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Walk a dataset, open every file, and report missing, corrupt or inconsistent files
    /// and disparity statistics per split. Exits non-zero when anything is wrong.
    Check {
        /// Dataset layout.
        #[arg(long, value_enum)]
        layout: CheckLayout,
        /// Dataset root.
        #[arg(long)]
        root: PathBuf,
        /// File list (required for `--layout list`; paths relative to --root).
        #[arg(long)]
        list: Option<PathBuf>,
        /// Scene Flow pass.
        #[arg(long, value_enum, default_value = "final")]
        pass: Pass,
        /// Scene Flow exclusion list.
        #[arg(long)]
        exclude: Option<PathBuf>,
        /// Disparities at or above this are counted as outside the evaluated range.
        #[arg(long, default_value_t = 192.0)]
        max_disp: f32,
        /// Decoding threads (`--threads`).
        #[command(flatten)]
        cpu: ThreadArgs,
        /// Write one JSON object to this file instead of printing a table (`-`: standard
        /// output; a bare `--json`, the old form, means `-`).
        #[arg(long, num_args = 0..=1)]
        json: Option<Option<PathBuf>>,
    },
    /// Apply augmentation steps to a pair (`--ops ... --out DIR`), or draw a picture of what
    /// training sees (`--grid FILE.png`, from a pair or a training config's dataset).
    Augment {
        /// Left view (PNG or JPEG).
        #[arg(long, requires = "right")]
        left: Option<PathBuf>,
        /// Right view.
        #[arg(long, requires = "left")]
        right: Option<PathBuf>,
        /// Left disparity (PFM, or KITTI 16-bit PNG: sparse, 0 = no value).
        #[arg(long, requires = "left")]
        disp: Option<PathBuf>,
        /// Steps applied in order, comma-separated: contrast=F, gamma=G, brightness=B, hue=H,
        /// saturation=S (prefix left: or right: for one view), vflip, scale=SX:SY,
        /// eraser=X:Y:W:H, yjitter=DY. Writes DIR/left.png, DIR/right.png, DIR/disp.pfm.
        #[arg(long, requires = "out", conflicts_with = "grid")]
        ops: Option<String>,
        /// Output folder of --ops.
        #[arg(long)]
        out: Option<PathBuf>,
        /// A training config: --grid draws from its training split with its [augment] and
        /// [train] crop.
        #[arg(long, conflicts_with = "left")]
        config: Option<PathBuf>,
        /// Preset for --grid (default: the config's [augment], else aanet).
        #[arg(long, value_enum)]
        preset: Option<Preset>,
        /// Seed of the --grid draws.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Rows (draws) of the --grid picture.
        #[arg(long, default_value_t = 4)]
        samples: usize,
        /// Write the picture of --samples draws here (PNG).
        #[arg(long)]
        grid: Option<PathBuf>,
        /// Disparity shown white in the picture.
        #[arg(long, default_value_t = 192.0)]
        max_disp: f32,
    },
    /// Print one JSON object with width, height, channels, valid, min, max, mean of a PFM or
    /// KITTI 16-bit PNG disparity file (PFM: non-finite invalid; PNG: 0 invalid).
    Stats {
        /// The file.
        file: PathBuf,
    },
}

fn main() -> ExitCode {
    ednet_cli::main_of("ednet-data", || run(Cli::parse()))
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Synth {
            layout,
            out,
            pairs,
            height,
            width,
            seed,
        } => {
            let report = write_tree(&SynthRequest {
                layout,
                out: out.clone(),
                pairs,
                height,
                width,
                seed,
            })?;
            println!(
                "wrote {} training and {} test pairs ({} files) to {}",
                report.train_pairs,
                report.test_pairs,
                report.files.len(),
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Check {
            layout,
            root,
            list,
            pass,
            exclude,
            max_disp,
            cpu,
            json,
        } => {
            let threads = cpu.count();
            let (spec, splits) = match layout {
                CheckLayout::Sceneflow => (
                    DatasetSpec::Sceneflow {
                        root,
                        pass,
                        exclude,
                    },
                    vec![("train", Split::Train), ("test", Split::Test)],
                ),
                CheckLayout::Kitti2012 | CheckLayout::Kitti2015 => {
                    let ground_truth = KittiGroundTruth::Occ;
                    let spec = if matches!(layout, CheckLayout::Kitti2012) {
                        DatasetSpec::Kitti2012 { root, ground_truth }
                    } else {
                        DatasetSpec::Kitti2015 { root, ground_truth }
                    };
                    (
                        spec,
                        vec![("training", Split::TrainAll), ("testing", Split::Test)],
                    )
                }
                CheckLayout::Middlebury => (
                    DatasetSpec::Middlebury {
                        root,
                        resolution: None,
                    },
                    vec![("training", Split::TrainAll), ("test", Split::Test)],
                ),
                CheckLayout::Eth3d => (
                    DatasetSpec::Eth3d { root },
                    vec![("training", Split::TrainAll), ("test", Split::Test)],
                ),
                CheckLayout::List => {
                    let Some(list) = list else {
                        bail!("--layout list needs --list FILE")
                    };
                    (
                        DatasetSpec::List {
                            root,
                            train: Some(list),
                            val: None,
                            test: None,
                        },
                        vec![("list", Split::Train)],
                    )
                }
            };
            let json = json.map(|path| {
                path.unwrap_or_else(|| {
                    eprintln!(
                        "ednet-data: warning: a bare --json is the old form; write --json - \
                         for standard output or --json FILE"
                    );
                    PathBuf::from("-")
                })
            });
            check(&spec, &splits, max_disp, threads, json.as_deref())
        }
        Command::Augment {
            left,
            right,
            disp,
            ops,
            out,
            config,
            preset,
            seed,
            samples,
            grid,
            max_disp,
        } => {
            let pair = left.zip(right).map(|(left, right)| StereoSample {
                name: left.display().to_string(),
                density: match &disp {
                    Some(d) if d.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) => {
                        GroundTruthDensity::Sparse
                    }
                    _ => GroundTruthDensity::Dense,
                },
                left,
                right,
                disparity: disp,
                right_disparity: None,
                evaluation: Default::default(),
            });
            match (ops, grid) {
                (Some(ops), None) => {
                    let Some(sample) = pair else {
                        bail!("--ops needs --left and --right")
                    };
                    let out = out.expect("clap requires --out with --ops");
                    apply_ops(&sample, &ops, &out)
                }
                (None, Some(grid)) => {
                    let (samples_list, section, crop) = match (pair, config) {
                        (Some(sample), None) => (vec![sample], AugmentSection::default(), None),
                        (None, Some(config)) => {
                            let view = TrainingView::load(&config)?;
                            let train = view
                                .dataset
                                .index(Split::Train)
                                .with_context(|| format!("{}: [dataset]", config.display()))?;
                            (train, view.augment, Some(view.crop))
                        }
                        _ => bail!("--grid needs --left and --right, or --config"),
                    };
                    let section = match preset {
                        Some(p) => AugmentSection::preset(p),
                        None => section,
                    };
                    let augment = section.resolve().map_err(anyhow::Error::msg)?;
                    let picture =
                        draw_grid(&samples_list, &augment, crop, seed, samples, max_disp)?;
                    write_rgb_png(&grid, &picture)?;
                    println!(
                        "wrote {} ({} draws, {} x {})",
                        grid.display(),
                        samples,
                        picture.width,
                        picture.height
                    );
                    Ok(ExitCode::SUCCESS)
                }
                _ => bail!("ednet-data augment needs --ops OPS --out DIR, or --grid FILE.png"),
            }
        }
        Command::Stats { file } => {
            let stats = file_stats(&file)?;
            println!("{}", serde_json::to_string(&stats)?);
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// `augment --ops`: the steps applied to a pair, written to `out`.
fn apply_ops(sample: &StereoSample, ops: &str, out: &Path) -> Result<ExitCode> {
    let steps = parse_ops(ops).map_err(|e| anyhow::anyhow!("--ops: {e}"))?;
    if steps.is_empty() {
        bail!("--ops names no step; the accepted forms are {FORMS}");
    }
    let mut views = StereoViews {
        left: read_rgb(&sample.left)?,
        right: read_rgb(&sample.right)?,
        disparity: sample.disparity.as_ref().map(read_disparity).transpose()?,
        right_disparity: None,
        sparse: sample.density == GroundTruthDensity::Sparse,
    };
    let size = |w: usize, h: usize| (w, h);
    let left_size = size(views.left.width, views.left.height);
    if size(views.right.width, views.right.height) != left_size
        || views
            .disparity
            .as_ref()
            .is_some_and(|d| size(d.width, d.height) != left_size)
    {
        bail!(
            "{}: the views and the disparity must have one size (left is {} x {})",
            sample.left.display(),
            left_size.0,
            left_size.1
        );
    }
    for step in &steps {
        step.apply(&mut views);
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_rgb_png(out.join("left.png"), &views.left)?;
    write_rgb_png(out.join("right.png"), &views.right)?;
    if let Some(d) = &views.disparity {
        write_disparity(out.join("disp.pfm"), d)?;
    }
    println!("wrote {} ({} steps)", out.display(), steps.len());
    Ok(ExitCode::SUCCESS)
}

fn check(
    spec: &DatasetSpec,
    splits: &[(&str, Split)],
    max_disp: f32,
    threads: usize,
    json: Option<&Path>,
) -> Result<ExitCode> {
    // The table goes to standard output unless the JSON does.
    let table = json.is_none_or(|p| p.as_os_str() != "-");
    let mut results = serde_json::Map::new();
    let mut ok = true;
    for (name, split) in splits {
        let entry = match spec.index(*split) {
            Ok(samples) => {
                let report = check_samples(&samples, max_disp, threads);
                ok &= !report.has_problems();
                if table {
                    print_report(name, &report);
                }
                serde_json::to_value(&report).context("serialising the report")?
            }
            Err(e) => {
                ok = false;
                if table {
                    println!("{name}: cannot index: {e}");
                }
                serde_json::json!({ "error": e.to_string() })
            }
        };
        results.insert((*name).to_string(), entry);
    }
    if let Some(path) = json {
        let value = serde_json::json!({ "ok": ok, "splits": results });
        write_output(path, &format!("{value}\n"))?;
    }
    if table {
        println!(
            "{}",
            if ok {
                "OK: no problem found"
            } else {
                "PROBLEMS FOUND (see above)"
            }
        );
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn print_report(name: &str, r: &SplitReport) {
    println!(
        "{name}: {} samples, {} readable, {} with ground truth",
        r.samples, r.readable, r.with_ground_truth
    );
    let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
    if r.with_ground_truth > 0 {
        println!(
            "  disparity: {} of {} pixels valid ({:.1} %), min {}, max {}, mean {}, {} at or above max_disp",
            r.disparity.valid,
            r.disparity_pixels,
            100.0 * r.disparity.valid as f64 / r.disparity_pixels.max(1) as f64,
            fmt(r.disparity.min),
            fmt(r.disparity.max),
            fmt(r.disparity.mean),
            r.above_max_disp
        );
    }
    for p in &r.missing {
        println!("  missing: {}", p.display());
    }
    for c in &r.corrupt {
        println!("  corrupt: {c}");
    }
    for m in &r.size_mismatches {
        println!("  {m}");
    }
}
