//! `ednet-bench`: speed and memory of EDNet on a backend. One measurement per process, so
//! that the peak resident memory belongs to that measurement alone.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args as ClapArgs, Parser, Subcommand};
use ednet_model::cpu::configure_cpu_threads;

use burn::tensor::{Device, Tensor, TensorData};
use ednet_data::loader::Batch;
use ednet_eval::resources::peak_rss_mb;
use ednet_model::backend::{BackendKind, inference_device, training_device};
use ednet_model::summary::ParameterSummary;
use ednet_model::{EdNet, EdNetConfig};
use ednet_train::loss::SCENEFLOW_WEIGHTS;
use ednet_train::step::{adam, train_step};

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
    /// Backend.
    #[arg(long, default_value = "flex")]
    backend: String,
    /// CPU threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Timed runs (the median is reported).
    #[arg(long, default_value_t = 5)]
    runs: usize,
    /// Untimed warm-up runs.
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    /// Also write the result as one JSON object to this file.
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
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Infer(c) => bench(c, Kind::Inference),
        Command::Train(c) => bench(c, Kind::TrainStep),
        Command::ForwardBackward(c) => bench(c, Kind::ForwardBackward),
        Command::Profile(c) => profile(c),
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
    if !c.height.is_multiple_of(64) || !c.width.is_multiple_of(64) || c.runs == 0 {
        bail!("--height and --width must be multiples of 64 and --runs at least 1");
    }
    configure_cpu_threads(c.threads).context("thread pool")?;
    let backend: BackendKind = c.backend.parse()?;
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
        if kind == Kind::TrainStep {
            let (next, loss) = train_step(
                model,
                &mut optimizer,
                &batch,
                SCENEFLOW_WEIGHTS,
                192.0,
                1e-4,
                &device,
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
        if run >= c.warmup {
            times.push(start.elapsed().as_secs_f64() * 1000.0);
        }
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let rss = peak_rss_mb();
    let kind = kind.name();
    println!(
        "| {kind} | {} x {} | batch {} | {backend} | {} threads | median {median:.0} ms (min {:.0}, max {:.0}, {} runs) | peak RSS {} MB |",
        c.height,
        c.width,
        c.batch,
        c.threads,
        times[0],
        times[times.len() - 1],
        times.len(),
        rss.map_or("?".into(), |r| format!("{r:.0}"))
    );
    if let Some(path) = c.json {
        let json = serde_json::json!({
            "kind": kind, "height": c.height, "width": c.width, "batch": c.batch,
            "backend": backend.name(), "threads": c.threads, "median_ms": median,
            "times_ms": times, "peak_rss_mb": rss,
        });
        std::fs::write(&path, json.to_string()).with_context(|| format!("{}", path.display()))?;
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
    times[times.len() / 2]
}

fn sync(t: Tensor<4>) {
    let _ = t.sum().into_scalar::<f32>();
}

fn profile(c: Common) -> Result<()> {
    use ednet_model::blocks::cost_volume::correlation_volume;
    configure_cpu_threads(c.threads).context("thread pool")?;
    let device = inference_device(c.backend.parse()?)?;
    let m = EdNet::new(&EdNetConfig::default(), &device);
    let (left, right) = (input(&c, 1, &device), input(&c, 2, &device));
    let (h, w, n) = (c.height, c.width, c.batch);
    let feat = |ch: usize, div: usize| Tensor::<4>::ones([n, ch, h / div, w / div], &device) * 0.5;
    let enc = |x: Tensor<4>| m.conv3.forward(m.conv2.forward(m.conv1.forward(x)));
    let (l3, r3) = (enc(left.clone()), enc(right.clone()));
    let levels = 24;
    let mut rows: Vec<(&str, f64)> = Vec::new();
    rows.push((
        "encoder conv1-conv3 (both views)",
        median_ms(c.runs, || {
            sync(enc(left.clone()));
            sync(enc(right.clone()));
        }),
    ));
    rows.push((
        "correlation volume",
        median_ms(c.runs, || {
            sync(correlation_volume(l3.clone(), r3.clone(), levels))
        }),
    ));
    rows.push((
        "conv_redir",
        median_ms(c.runs, || sync(m.conv_redir.forward(l3.clone()))),
    ));
    let (compress, conv3d) = (
        m.conv_compress.as_ref().unwrap(),
        m.conv3d.as_ref().unwrap(),
    );
    rows.push((
        "squeezed concatenation (compress + 3-D convs)",
        median_ms(c.runs, || {
            sync(conv3d.forward(
                compress.forward(l3.clone()),
                compress.forward(r3.clone()),
                levels,
            ))
        }),
    ));
    let combined = feat(80, 8);
    rows.push((
        "aggregation conv3_1-conv6_1",
        median_ms(c.runs, || {
            let x = m.conv3_1.forward(combined.clone());
            let x = m.conv4_1.forward(m.conv4.forward(x));
            let x = m.conv5_1.forward(m.conv5.forward(x));
            sync(m.conv6_1.forward(m.conv6.forward(x)));
        }),
    ));
    let step =
        |up: &ednet_model::blocks::conv::UpConv,
         i: &burn::nn::conv::ConvTranspose2d,
         x: Tensor<4>,
         skip: Tensor<4>| { i.forward(Tensor::cat(vec![up.forward(x), skip], 1)) };
    rows.push((
        "decoder iconv5-iconv0 + disp3",
        median_ms(c.runs, || {
            let i5 = step(&m.upconv5, &m.iconv5, feat(1024, 64), feat(512, 32));
            let i4 = step(&m.upconv4, &m.iconv4, i5, feat(512, 16));
            let i3 = step(&m.upconv3, &m.iconv3, i4, feat(256, 8));
            sync(m.disp3.forward(i3.clone()));
            let i2 = step(&m.upconv2, &m.iconv2, i3, feat(128, 4));
            let i1 = step(&m.upconv1, &m.iconv1, i2, feat(64, 2));
            sync(step(&m.upconv0, &m.iconv0, i1, feat(3, 1)));
        }),
    ));
    for (name, module, ch, div) in [
        ("residual module 1/4", &m.res_submodule_2, 64, 4),
        ("residual module 1/2", &m.res_submodule_1, 32, 2),
        ("residual module 1/1", &m.res_submodule_0, 32, 1),
    ] {
        let module = module.as_ref().unwrap();
        let up = feat(1, div) * 20.0;
        rows.push((
            name,
            median_ms(c.runs, || {
                sync(module.forward(left.clone(), right.clone(), up.clone(), feat(ch, div)))
            }),
        ));
    }
    let total: f64 = rows.iter().map(|r| r.1).sum();
    println!(
        "| stage ({} x {}, batch {}, {} threads) | ms | share |",
        h, w, n, c.threads
    );
    println!("| --- | --- | --- |");
    for (name, ms) in rows {
        println!("| {name} | {ms:.0} | {:.0} % |", 100.0 * ms / total);
    }
    println!("| sum of stages | {total:.0} | |");
    Ok(())
}
