//! What the kernel benchmarks share: their inputs, their arguments and the alternating
//! comparison of two implementations.

use std::time::Instant;

/// Deterministic values in [-1, 1).
pub fn values(len: usize, seed: usize) -> Vec<f32> {
    (0..len)
        .map(|i| (((i + seed) * 2_654_435_761) % 2000) as f32 / 1000.0 - 1.0)
        .collect()
}

/// The command line `[ROUNDS [HEIGHT WIDTH]] [NAME...]`, with the process set up as the
/// binaries run (freed memory kept for reuse, subnormals flushed, one worker per core).
pub struct Args {
    /// Alternating rounds per comparison.
    pub rounds: usize,
    /// Image size the layers are scaled from.
    pub height: usize,
    pub width: usize,
    /// Only the layers whose name contains one of these (all when empty).
    names: Vec<String>,
}

impl Args {
    /// The arguments, with 5 rounds and `size` by default.
    pub fn from_command_line(size: (usize, usize)) -> Self {
        ednet_backend::cpu::configure_cpu_threads(0).expect("thread pool");
        let (numbers, names): (Vec<String>, Vec<String>) = std::env::args()
            .skip(1)
            .filter(|a| a != "--bench")
            .partition(|a| a.parse::<usize>().is_ok());
        let numbers: Vec<usize> = numbers.iter().filter_map(|a| a.parse().ok()).collect();
        let (height, width) = match numbers[..] {
            [_, h, w, ..] => (h, w),
            _ => size,
        };
        Args {
            rounds: numbers.first().copied().unwrap_or(5),
            height,
            width,
            names,
        }
    }

    /// Whether the layer `name` was asked for.
    pub fn wants(&self, name: &str) -> bool {
        self.names.is_empty() || self.names.iter().any(|n| name.contains(n.as_str()))
    }
}

fn seconds<T>(f: impl FnOnce() -> T) -> f64 {
    let start = Instant::now();
    std::hint::black_box(f());
    start.elapsed().as_secs_f64()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// `a` and `b` alternating for `rounds` rounds after a warm-up: the median milliseconds of
/// each and the median ratio `b / a` with its range, as Markdown table cells.
pub fn compare<A, B>(rounds: usize, a: impl Fn() -> A, b: impl Fn() -> B) -> String {
    let (_, _) = (a(), b()); // warm-up: buffers, pages, caches
    let (mut ta, mut tb, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..rounds {
        let (x, y) = (seconds(&a), seconds(&b));
        ta.push(x);
        tb.push(y);
        ratios.push(y / x);
    }
    let (lo, hi) = ratios
        .iter()
        .fold((f64::MAX, f64::MIN), |(l, h), r| (l.min(*r), h.max(*r)));
    format!(
        "{:.1} | {:.1} | {:.2} ({lo:.2}-{hi:.2})",
        1e3 * median(ta),
        1e3 * median(tb),
        median(ratios)
    )
}
