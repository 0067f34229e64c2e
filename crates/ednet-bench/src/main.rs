//! `ednet-bench`: speed and memory of EDNet on a backend. One measurement per process, so
//! that the peak resident memory belongs to that measurement alone.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::tensor::{Device, Tensor, TensorData};
use clap::{Args as ClapArgs, Parser, Subcommand};
use ednet_backend::cli::BackendArgs;
use ednet_backend::device::{BackendKind, inference_device, training_device};
use ednet_backend::resources::peak_rss_mb;
use ednet_data::fs::write_output;
use ednet_data::loader::Batch;
use ednet_model::summary::ParameterSummary;
use ednet_model::{EdNet, EdNetConfig};
use ednet_train::loss::SCENEFLOW_WEIGHTS;
use ednet_train::optim::adam;
use ednet_train::step::train_step;

/// Benchmarks of EDNet-F: median milliseconds over timed runs after warm-up, and the
/// process's peak resident memory.
#[derive(Parser)]
#[command(name = "ednet-bench", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(ClapArgs, Clone)]
struct Common {
    /// Input height (a multiple of 64).
    #[arg(long)]
    height: usize,
    /// Input width (a multiple of 64).
    #[arg(long)]
    width: usize,
    /// Batch size.
    #[arg(long, default_value_t = 1)]
    batch: usize,
    /// Backend (default flex) and CPU threads (default: one per core).
    #[command(flatten)]
    run_on: BackendArgs,
    /// Timed runs (the median is reported).
    #[arg(long, default_value_t = 5)]
    runs: usize,
    /// Untimed warm-up runs.
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    /// Also write the result as one JSON object to this file (`-`: standard output).
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// Eval-mode forward (inference) time per batch.
    Infer(Common),
    /// A whole training step: forward, multi-scale smooth-L1 loss, backward and Adam.
    Train(Common),
    /// Training-mode forward + a plain mean loss + backward (no optimiser step).
    ForwardBackward(Common),
    /// Parameters per block of EDNet-F.
    Summary,
    /// Inference time per stage of the network (each stage run on its real input shape).
    Profile(Common),
    /// Inference time of each kernel call on the CPU (convolutions, batch norm, rectifiers,
    /// biases, cost volumes), summed by operation, shape and kernel.
    Layers(Common),
}

fn main() -> ExitCode {
    ednet_backend::cli::main_of("ednet-bench", || {
        run(Cli::parse()).map(|()| ExitCode::SUCCESS)
    })
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Infer(c) => bench(c, Kind::Inference),
        Command::Train(c) => bench(c, Kind::TrainStep),
        Command::ForwardBackward(c) => bench(c, Kind::ForwardBackward),
        Command::Profile(c) => profile(c),
        Command::Layers(c) => layers(c),
        Command::Summary => {
            println!(
                "{}",
                ParameterSummary::of(&EdNet::new(&EdNetConfig::default(), &Device::flex()))
            );
            Ok(())
        }
    }
}

fn input(c: &Common, seed: usize, device: &Device) -> Tensor<4> {
    let n = c.batch * 3 * c.height * c.width;
    let values: Vec<f32> = (0..n)
        .map(|i| (((i + seed) * 2654435761) % 2000) as f32 / 1000.0 - 1.0)
        .collect();
    Tensor::from_data(
        TensorData::new(values, [c.batch, 3, c.height, c.width]),
        device,
    )
}

/// The number of CPU threads: `--threads`, one per core when it is 0 or absent.
fn threads_in_use(run_on: &BackendArgs) -> usize {
    run_on.cpu.count()
}

/// What one timed run does.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    Inference,
    ForwardBackward,
    TrainStep,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Inference => "inference",
            Kind::ForwardBackward => "forward+backward",
            Kind::TrainStep => "train step",
        }
    }
}

/// A batch of the benchmark's input with a smooth synthetic disparity target.
fn train_batch(c: &Common) -> Batch {
    let n = c.batch * 3 * c.height * c.width;
    let view = |seed: usize| -> Vec<f32> {
        (0..n)
            .map(|i| (((i + seed) * 2654435761) % 2000) as f32 / 1000.0 - 1.0)
            .collect()
    };
    let disparity = (0..c.batch * c.height * c.width)
        .map(|i| 1.0 + ((i % c.width) as f32 / c.width as f32) * 100.0)
        .collect();
    Batch {
        index: 0,
        names: (0..c.batch).map(|i| format!("bench-{i}")).collect(),
        height: c.height,
        width: c.width,
        left: view(1),
        right: view(2),
        disparity: Some(disparity),
    }
}

fn bench(c: Common, kind: Kind) -> Result<()> {
    let backward = kind != Kind::Inference;
    check_sizes(&c)?;
    c.run_on
        .configure_cpu(0)
        .context("setting up the CPU runtime")?;
    let backend = c.run_on.backend_or(BackendKind::Flex);
    let threads = threads_in_use(&c.run_on);
    let device = if backward {
        training_device(backend)?
    } else {
        inference_device(backend)?
    };
    let mut model = EdNet::new_seeded(&EdNetConfig::default(), &device, 0);
    let (left, right) = (input(&c, 1, &device), input(&c, 2, &device));
    let batch = train_batch(&c);
    let mut optimizer = adam(0.9, 0.999);
    let mut times = Vec::new();
    for run in 0..c.warmup + c.runs {
        let start = Instant::now();
        // On a worker of the pool, as the training and inference binaries run their steps.
        let (optimizer, left, right, batch, device) =
            (&mut optimizer, &left, &right, &batch, &device);
        model = ednet_backend::cpu::on_worker(move || -> Result<EdNet> {
            let mut model = model;
            if kind == Kind::TrainStep {
                let (next, loss) = train_step(
                    model,
                    optimizer,
                    batch,
                    SCENEFLOW_WEIGHTS,
                    192.0,
                    1e-4,
                    device,
                );
                model = next;
                loss.context("training step")?;
                // Read one parameter back so that lazy backends finish the update.
                let _ = model.conv1.conv.weight.val().sum().into_scalar::<f32>();
            } else if backward {
                let out = model.forward_multiscale(left.clone(), right.clone());
                let loss = out.full.mean() * 1.0
                    + out.half.mean() * 0.8
                    + out.quarter.mean() * 0.8
                    + out.eighth.mean() * 0.6;
                let grads = loss.backward();
                // Read one gradient back so that lazy backends finish the work.
                let g = model
                    .conv1
                    .conv
                    .weight
                    .val()
                    .grad(&grads)
                    .context("no gradient")?;
                let _ = g.sum().into_scalar::<f32>();
            } else {
                let _ = model
                    .forward(left.clone(), right.clone())
                    .sum()
                    .into_scalar::<f32>();
            }
            Ok(model)
        })?;
        // GPU backends run asynchronously: wait for the device before reading the clock.
        device
            .sync()
            .map_err(|e| anyhow::anyhow!("{backend}: the device failed: {e:?}"))?;
        if run >= c.warmup {
            times.push(start.elapsed().as_secs_f64() * 1000.0);
        }
    }
    times.sort_by(f64::total_cmp);
    let median = median_of_sorted(&times);
    let rss = peak_rss_mb();
    // What the device's allocator holds after the runs: its high-water mark, as it keeps
    // freed pages for reuse (`None` on the CPU backends, which do not report it).
    let device_mb = device
        .memory_pool_usage()
        .map(|u| u.bytes_reserved as f64 / (1024.0 * 1024.0));
    let kind = kind.name();
    println!(
        "| {kind} | {} x {} | batch {} | {backend} | {} threads | median {median:.0} ms (min {:.0}, max {:.0}, {} runs) | peak RSS {} MB | device memory {} |",
        c.height,
        c.width,
        c.batch,
        threads,
        times[0],
        times[times.len() - 1],
        times.len(),
        rss.map_or("?".into(), |r| format!("{r:.0}")),
        device_mb.map_or("-".into(), |m| format!("{m:.0} MB"))
    );
    if let Some(path) = c.json {
        let json = serde_json::json!({
            "kind": kind, "height": c.height, "width": c.width, "batch": c.batch,
            "backend": backend.name(), "threads": threads, "median_ms": median,
            "times_ms": times, "peak_rss_mb": rss, "device_reserved_mb": device_mb,
        });
        write_output(&path, &format!("{json}\n"))?;
    }
    Ok(())
}

/// The input size and run count every measurement needs: sides that are multiples of 64
/// (the encoder goes down to 1/64) and at least one timed run.
fn check_sizes(c: &Common) -> Result<()> {
    if !c.height.is_multiple_of(64) || !c.width.is_multiple_of(64) || c.runs == 0 {
        bail!("--height and --width must be multiples of 64 and --runs at least 1");
    }
    Ok(())
}

/// Runs `f` `runs` times after one warm-up and returns the median milliseconds; `f` must
/// read its result back so that lazy backends finish.
fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut times: Vec<f64> = (0..runs.max(1))
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64() * 1000.0
        })
        .collect();
    times.sort_by(f64::total_cmp);
    median_of_sorted(&times)
}

/// The median of sorted, non-empty `values`: the middle one, or the mean of the middle two
/// for an even count (so that two runs report their mean, not the slower one).
fn median_of_sorted(values: &[f64]) -> f64 {
    let mid = values.len() / 2;
    if values.len().is_multiple_of(2) {
        (values[mid - 1] + values[mid]) / 2.0
    } else {
        values[mid]
    }
}

fn sync(t: Tensor<4>) {
    let _ = t.sum().into_scalar::<f32>();
}

/// Inference time of each of the network's five stages, each run on the real output of
/// the stages before it.
fn profile(c: Common) -> Result<()> {
    check_sizes(&c)?;
    c.run_on
        .configure_cpu(0)
        .context("setting up the CPU runtime")?;
    let device = inference_device(c.run_on.backend_or(BackendKind::Flex))?;
    let m = EdNet::new(&EdNetConfig::default(), &device);
    let (left, right) = (input(&c, 1, &device), input(&c, 2, &device));
    let (l, r) = (m.features(left.clone()), m.features(right.clone()));
    let volume = m.cost_volume(l.conv3.clone(), r.conv3.clone());
    let aggregated = m.aggregation(volume.clone());
    let decoded = m.decoder(aggregated.clone(), &l, &left);
    let rows: Vec<(&str, f64)> = vec![
        (
            "features: encoder conv1-conv3 (both views)",
            median_ms(c.runs, || {
                sync(m.features(left.clone()).conv3);
                sync(m.features(right.clone()).conv3);
            }),
        ),
        (
            "cost volumes: redir + correlation + squeezed concatenation",
            median_ms(c.runs, || {
                sync(m.cost_volume(l.conv3.clone(), r.conv3.clone()))
            }),
        ),
        (
            "aggregation: conv3_1-conv6_1",
            median_ms(c.runs, || sync(m.aggregation(volume.clone()).conv6_1)),
        ),
        (
            "decoder: upconv5-upconv0, iconv5-iconv0, disp3",
            median_ms(c.runs, || {
                sync(m.decoder(aggregated.clone(), &l, &left).iconv0)
            }),
        ),
        (
            "refinement: residual modules 1/4, 1/2, 1/1",
            median_ms(c.runs, || {
                sync(m.refinement(decoded.clone(), &left, &right).full)
            }),
        ),
    ];
    let total: f64 = rows.iter().map(|r| r.1).sum();
    println!(
        "| stage ({} x {}, batch {}, {} threads) | ms | share |",
        c.height,
        c.width,
        c.batch,
        threads_in_use(&c.run_on)
    );
    println!("| --- | --- | --- |");
    for (name, ms) in rows {
        println!("| {name} | {ms:.0} | {:.0} % |", 100.0 * ms / total);
    }
    println!("| sum of stages | {total:.0} | |");
    Ok(())
}

/// Inference time of every timed kernel call on the CPU backend (convolutions, batch norm,
/// rectifiers, biases, cost volumes), summed per label (operation, shape and kernel) over
/// `runs` timed forward passes after the warm-up, as milliseconds per forward pass.
fn layers(c: Common) -> Result<()> {
    use ednet_backend::kernels::timings::{record_kernel_timings, take_kernel_timings};
    check_sizes(&c)?;
    c.run_on
        .configure_cpu(0)
        .context("setting up the CPU runtime")?;
    let backend = c.run_on.backend_or(BackendKind::Flex);
    if backend != BackendKind::Flex {
        bail!("`layers` times the burn-flex kernels: run it on the flex backend");
    }
    let device = inference_device(backend)?;
    let model = EdNet::new_seeded(&EdNetConfig::default(), &device, 0);
    let (left, right) = (input(&c, 1, &device), input(&c, 2, &device));
    let forward =
        || ednet_backend::cpu::on_worker(|| sync(model.forward(left.clone(), right.clone())));
    for _ in 0..c.warmup {
        forward();
    }
    let runs = c.runs;
    record_kernel_timings(true);
    let start = Instant::now();
    for _ in 0..runs {
        forward();
    }
    let total_ms = start.elapsed().as_secs_f64() * 1e3 / runs as f64;
    record_kernel_timings(false);
    let rows = per_label(&take_kernel_timings(), runs);
    let kernels_ms: f64 = rows.iter().map(|r| r.ms).sum();
    println!(
        "| kernel call ({} x {}, batch {}, {} threads, {runs} runs) | calls per pass | ms per pass | share of the pass |",
        c.height,
        c.width,
        c.batch,
        threads_in_use(&c.run_on)
    );
    println!("| --- | --- | --- | --- |");
    for row in &rows {
        println!(
            "| {} | {} | {:.1} | {:.1} % |",
            row.label,
            row.calls,
            row.ms,
            100.0 * row.ms / total_ms
        );
    }
    println!(
        "| all timed kernels | {} | {kernels_ms:.0} | {:.0} % |",
        rows.iter().map(|r| r.calls).sum::<usize>(),
        100.0 * kernels_ms / total_ms
    );
    println!("| whole forward pass | | {total_ms:.0} | 100 % |");
    Ok(())
}

/// One label's calls in a forward pass.
#[derive(Debug, PartialEq)]
struct LabelRow {
    label: String,
    /// Calls per forward pass.
    calls: usize,
    /// Milliseconds per forward pass.
    ms: f64,
}

/// The timings of `runs` forward passes summed per label and divided by `runs`, the
/// costliest first (ties by label).
fn per_label(
    timings: &[ednet_backend::kernels::timings::KernelTiming],
    runs: usize,
) -> Vec<LabelRow> {
    let mut sums: std::collections::BTreeMap<&str, (usize, f64)> = Default::default();
    for t in timings {
        let entry = sums.entry(&t.label).or_default();
        entry.0 += 1;
        entry.1 += t.ms;
    }
    let mut rows: Vec<LabelRow> = sums
        .into_iter()
        .map(|(label, (calls, ms))| LabelRow {
            label: label.to_string(),
            calls: calls / runs,
            ms: ms / runs as f64,
        })
        .collect();
    rows.sort_by(|a, b| b.ms.total_cmp(&a.ms).then_with(|| a.label.cmp(&b.label)));
    rows
}

#[cfg(test)]
mod tests {
    use super::{LabelRow, median_of_sorted, per_label};
    use ednet_backend::kernels::timings::KernelTiming;

    #[test]
    fn kernel_timings_are_summed_per_label_and_pass() {
        let t = |label: &str, ms: f64| KernelTiming {
            label: label.into(),
            ms,
        };
        // Two passes: "a" twice per pass, "b" once.
        let timings = [
            t("a", 1.0),
            t("b", 10.0),
            t("a", 2.0),
            t("a", 3.0),
            t("b", 14.0),
            t("a", 4.0),
        ];
        let row = |label: &str, calls, ms| LabelRow {
            label: label.into(),
            calls,
            ms,
        };
        assert_eq!(
            per_label(&timings, 2),
            [row("b", 1, 12.0), row("a", 2, 5.0)]
        );
    }

    #[test]
    fn the_median_is_the_middle_value_or_the_mean_of_the_middle_two() {
        assert_eq!(median_of_sorted(&[7.0]), 7.0);
        assert_eq!(median_of_sorted(&[1.0, 2.0, 9.0]), 2.0);
        assert_eq!(median_of_sorted(&[8888.0, 15957.0]), 12422.5);
        assert_eq!(median_of_sorted(&[1.0, 2.0, 4.0, 100.0]), 3.0);
    }
}
