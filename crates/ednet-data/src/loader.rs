//! A parallel batch loader: decodes, crops and normalises samples on worker threads ahead
//! of the consumer, and yields batches in a fixed order.
//!
//! Determinism: the order of an epoch is a function of `(seed, epoch)` alone, and the
//! random crop and augmentation of a sample a function of `(seed, epoch, sample index)`
//! alone, so the batches are bit-identical whatever the number of workers (including none).
//! Back-pressure: workers never run more than `prefetch` batches ahead of the consumer.

use std::collections::BTreeMap;
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;

use rand::seq::SliceRandom;

use crate::augment::{Augmentation, StereoViews};
use crate::disparity::{DisparityMap, read_disparity};
use crate::error::{DataError, Result};
use crate::image_io::{RgbImage, read_rgb};
use crate::sample::{GroundTruthDensity, StereoSample};
use crate::seed::rng_for;
use crate::transforms::{CropWindow, crop_disparity, crop_rgb, normalize_imagenet};

/// How batches are formed.
#[derive(Debug, Clone, PartialEq)]
pub struct LoaderConfig {
    /// Samples per batch.
    pub batch_size: usize,
    /// Random crop `(height, width)`, the same window on both views and the disparity;
    /// `None` keeps full images (then every image of a batch must have the same size).
    pub crop: Option<(usize, usize)>,
    /// Shuffle the samples at every epoch.
    pub shuffle: bool,
    /// Drop a last, incomplete batch.
    pub drop_last: bool,
    /// Worker threads (0 = decode on the consumer's thread).
    pub workers: usize,
    /// Batches decoded ahead of the consumer at most.
    pub prefetch: usize,
    /// Seed of shuffling, cropping and augmentation.
    pub seed: u64,
    /// Training-time augmentation ([`Augmentation::none`] by default).
    pub augment: Augmentation,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        LoaderConfig {
            batch_size: 1,
            crop: None,
            shuffle: false,
            drop_last: false,
            workers: 2,
            prefetch: 4,
            seed: 0,
            augment: Augmentation::none(),
        }
    }
}

/// One sample after decoding and transforms.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedSample {
    /// The sample's name.
    pub name: String,
    /// Height after cropping.
    pub height: usize,
    /// Width after cropping.
    pub width: usize,
    /// Left view, `3 x H x W`, ImageNet-normalised.
    pub left: Vec<f32>,
    /// Right view, `3 x H x W`, ImageNet-normalised.
    pub right: Vec<f32>,
    /// Left disparity, `H x W`, as stored (invalid pixels 0 or non-finite).
    pub disparity: Option<Vec<f32>>,
}

/// A batch of samples, in NCHW layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// Position of the batch in its epoch.
    pub index: usize,
    /// Names of the samples, in batch order.
    pub names: Vec<String>,
    /// Height of every sample.
    pub height: usize,
    /// Width of every sample.
    pub width: usize,
    /// `N x 3 x H x W` left views.
    pub left: Vec<f32>,
    /// `N x 3 x H x W` right views.
    pub right: Vec<f32>,
    /// `N x H x W` ground truth, when every sample of the batch has one.
    pub disparity: Option<Vec<f32>>,
}

impl Batch {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether the batch holds no sample (never the case for a loader's batches).
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }
}

fn check_same_size(
    first: (&std::path::Path, usize, usize),
    other: (&std::path::Path, usize, usize),
) -> Result<()> {
    if (first.1, first.2) != (other.1, other.2) {
        return Err(DataError::SizeMismatch {
            first: first.0.to_path_buf(),
            first_size: (first.1, first.2),
            second: other.0.to_path_buf(),
            second_size: (other.1, other.2),
        });
    }
    Ok(())
}

/// Reads a sample's files and checks that their sizes agree.
pub fn read_sample(sample: &StereoSample) -> Result<(RgbImage, RgbImage, Option<DisparityMap>)> {
    let left = read_rgb(&sample.left)?;
    let right = read_rgb(&sample.right)?;
    check_same_size(
        (&sample.left, left.width, left.height),
        (&sample.right, right.width, right.height),
    )?;
    let disparity = match &sample.disparity {
        Some(path) => {
            let d = read_disparity(path)?;
            check_same_size(
                (&sample.left, left.width, left.height),
                (path, d.width, d.height),
            )?;
            Some(d)
        }
        None => None,
    };
    Ok((left, right, disparity))
}

/// The tag that separates a sample's augmentation stream from its crop stream.
const AUGMENT_STREAM: u64 = 0xA06;

/// Reads, augments, crops and normalises one sample (see [`augmented_views`]).
pub fn load_sample(
    sample: &StereoSample,
    crop: Option<(usize, usize)>,
    augment: &Augmentation,
    rng_parts: &[u64],
) -> Result<LoadedSample> {
    let views = augmented_views(sample, crop, augment, rng_parts)?;
    Ok(LoadedSample {
        name: sample.name.clone(),
        height: views.left.height,
        width: views.left.width,
        left: normalize_imagenet(&views.left),
        right: normalize_imagenet(&views.right),
        disparity: views.disparity.map(|d| d.data),
    })
}

/// Reads, augments and crops one sample: what training sees before normalisation.
/// `rng_parts` seeds the crop window (the generator of `rng_parts` alone) and the
/// augmentation (`rng_parts` and a tag of its own), so a sample's crop does not depend on
/// the augmentation's parameters.
pub fn augmented_views(
    sample: &StereoSample,
    crop: Option<(usize, usize)>,
    augment: &Augmentation,
    rng_parts: &[u64],
) -> Result<StereoViews> {
    let (left, right, disparity) = read_sample(sample)?;
    let right_disparity = if augment.hflip > 0.0 && disparity.is_some() {
        let path = sample.right_disparity.as_ref().ok_or_else(|| {
            DataError::format(
                &sample.left,
                "augment.hflip needs the right view's disparity ground truth, which this \
                 sample does not have",
            )
        })?;
        let map = read_disparity(path)?;
        check_same_size(
            (&sample.left, left.width, left.height),
            (path, map.width, map.height),
        )?;
        Some(map)
    } else {
        None
    };
    let draw = augment.draw(
        &mut rng_for(&[rng_parts, &[AUGMENT_STREAM]].concat()),
        (left.height, left.width),
        crop,
    );
    let mut views = StereoViews {
        left,
        right,
        disparity,
        right_disparity,
        sparse: sample.density == GroundTruthDensity::Sparse,
    };
    draw.scale_views(&mut views);
    if let Some((ch, cw)) = crop {
        let mut rng = rng_for(rng_parts);
        let (height, width) = (views.left.height, views.left.width);
        let win = CropWindow::random(&mut rng, height, width, ch, cw)
            .map_err(|e| DataError::format(&sample.left, e.to_string()))?;
        let right_win = win.shifted_rows(draw.y_offset, height);
        let named = |path: &std::path::Path, e: DataError| DataError::format(path, e.to_string());
        views.left = crop_rgb(&views.left, win).map_err(|e| named(&sample.left, e))?;
        views.right = crop_rgb(&views.right, right_win).map_err(|e| named(&sample.right, e))?;
        let disparity_path = sample.disparity.as_deref().unwrap_or(&sample.left);
        let crop_map = |map: Option<DisparityMap>, win| {
            map.map(|d| crop_disparity(&d, win).map_err(|e| named(disparity_path, e)))
                .transpose()
        };
        views.disparity = crop_map(views.disparity.take(), win)?;
        views.right_disparity = crop_map(views.right_disparity.take(), right_win)?;
    }
    draw.finish(&mut views)
        .map_err(|reason| DataError::format(&sample.left, reason))?;
    Ok(views)
}

/// Stacks loaded samples into a batch; sizes must agree.
fn collate(index: usize, samples: Vec<(LoadedSample, &StereoSample)>) -> Result<Batch> {
    let (first, first_sample) = &samples[0];
    let (height, width) = (first.height, first.width);
    let first_path = first_sample.left.clone();
    let with_gt = samples.iter().all(|(s, _)| s.disparity.is_some());
    let mut batch = Batch {
        index,
        names: Vec::with_capacity(samples.len()),
        height,
        width,
        left: Vec::with_capacity(samples.len() * 3 * height * width),
        right: Vec::with_capacity(samples.len() * 3 * height * width),
        disparity: with_gt.then(|| Vec::with_capacity(samples.len() * height * width)),
    };
    for (s, sample) in samples {
        check_same_size(
            (&first_path, width, height),
            (&sample.left, s.width, s.height),
        )?;
        batch.names.push(s.name);
        batch.left.extend_from_slice(&s.left);
        batch.right.extend_from_slice(&s.right);
        if let (Some(all), Some(d)) = (batch.disparity.as_mut(), s.disparity) {
            all.extend_from_slice(&d);
        }
    }
    Ok(batch)
}

/// Produces the batches of each epoch of a list of samples.
#[derive(Debug, Clone)]
pub struct BatchLoader {
    samples: Arc<Vec<StereoSample>>,
    config: LoaderConfig,
}

impl BatchLoader {
    /// A loader over `samples`. Errors on an empty list or a zero batch size.
    pub fn new(samples: Vec<StereoSample>, config: LoaderConfig) -> Result<Self> {
        if samples.is_empty() {
            return Err(DataError::Invalid("the loader was given no sample".into()));
        }
        if config.batch_size == 0 {
            return Err(DataError::Invalid("batch size must be at least 1".into()));
        }
        if config.drop_last && samples.len() < config.batch_size {
            return Err(DataError::Invalid(format!(
                "{} samples cannot fill one batch of {} with drop_last",
                samples.len(),
                config.batch_size
            )));
        }
        if config.augment.hflip > 0.0 {
            let lacking: Vec<&StereoSample> = samples
                .iter()
                .filter(|s| s.disparity.is_some() && s.right_disparity.is_none())
                .collect();
            if let Some(first) = lacking.first() {
                return Err(DataError::Invalid(format!(
                    "augment.hflip = {} needs the right view's disparity ground truth, which \
                     {} of the {} samples do not have (e.g. {}); Scene Flow has it as \
                     disparity/.../right/*.pfm, KITTI, Middlebury and file lists do not: set \
                     augment.hflip = 0",
                    config.augment.hflip,
                    lacking.len(),
                    samples.len(),
                    first.left.display()
                )));
            }
        }
        Ok(BatchLoader {
            samples: Arc::new(samples),
            config,
        })
    }

    /// The samples, in index order.
    pub fn samples(&self) -> &[StereoSample] {
        &self.samples
    }

    /// The configuration.
    pub fn config(&self) -> &LoaderConfig {
        &self.config
    }

    /// Batches in each epoch.
    pub fn batches_per_epoch(&self) -> usize {
        let n = self.samples.len();
        if self.config.drop_last {
            n / self.config.batch_size
        } else {
            n.div_ceil(self.config.batch_size)
        }
    }

    /// The sample indices of `epoch`, in visiting order.
    pub fn epoch_order(&self, epoch: u64) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.samples.len()).collect();
        if self.config.shuffle {
            order.shuffle(&mut rng_for(&[self.config.seed, 0x5417, epoch]));
        }
        order.truncate(self.batches_per_epoch() * self.config.batch_size);
        order
    }

    /// Builds batch `index` of an epoch order.
    fn make_batch(
        samples: &[StereoSample],
        config: &LoaderConfig,
        order: &[usize],
        epoch: u64,
        index: usize,
    ) -> Result<Batch> {
        let start = index * config.batch_size;
        let end = (start + config.batch_size).min(order.len());
        let loaded = order[start..end]
            .iter()
            .map(|&i| {
                let sample = &samples[i];
                let parts = [config.seed, 0xC409, epoch, i as u64];
                load_sample(sample, config.crop, &config.augment, &parts).map(|l| (l, sample))
            })
            .collect::<Result<Vec<_>>>()?;
        collate(index, loaded)
    }

    /// The batches of `epoch`, starting at batch `first_batch` (0 for a whole epoch; a
    /// resumed run passes the batch it stopped at and gets exactly the remaining batches).
    pub fn epoch(&self, epoch: u64, first_batch: usize) -> EpochBatches {
        let order = Arc::new(self.epoch_order(epoch));
        let total = self.batches_per_epoch();
        let state = Arc::new(Shared {
            queue: Mutex::new(Queue {
                next_claim: first_batch,
                next_yield: first_batch,
                ready: BTreeMap::new(),
                cancelled: false,
            }),
            changed: Condvar::new(),
        });
        let workers = (0..self.config.workers)
            .map(|_| {
                let (samples, config, order, state) = (
                    self.samples.clone(),
                    self.config.clone(),
                    order.clone(),
                    state.clone(),
                );
                std::thread::spawn(move || worker(&samples, &config, &order, epoch, total, &state))
            })
            .collect();
        EpochBatches {
            loader: self.clone(),
            order,
            epoch,
            total,
            state,
            workers,
        }
    }
}

struct Queue {
    next_claim: usize,
    next_yield: usize,
    ready: BTreeMap<usize, Result<Batch>>,
    cancelled: bool,
}

struct Shared {
    queue: Mutex<Queue>,
    changed: Condvar,
}

impl Shared {
    /// The queue. Its lock is held only for counter updates and map insertions and removals,
    /// each complete or not begun, so a panic elsewhere while it was held leaves a usable
    /// queue: carry on rather than cascade the panic into every thread.
    fn lock(&self) -> MutexGuard<'_, Queue> {
        self.queue.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Waits for a change of the queue ([`Shared::lock`] on poisoning).
    fn wait<'a>(&self, guard: MutexGuard<'a, Queue>) -> MutexGuard<'a, Queue> {
        self.changed
            .wait(guard)
            .unwrap_or_else(PoisonError::into_inner)
    }
}

/// The batch at `index`, or an error naming it when making it panicked: with workers, the
/// consumer waiting for that batch gets the error instead of waiting forever; without, the
/// same error as with them.
fn batch_or_error(
    samples: &[StereoSample],
    config: &LoaderConfig,
    order: &[usize],
    epoch: u64,
    index: usize,
) -> Result<Batch> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        BatchLoader::make_batch(samples, config, order, epoch, index)
    }))
    .unwrap_or_else(|panic| {
        let message = panic
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| panic.downcast_ref::<&str>().copied())
            .unwrap_or("no message");
        Err(DataError::Invalid(format!(
            "loading batch {index} of epoch {epoch} panicked: {message}"
        )))
    })
}

fn worker(
    samples: &[StereoSample],
    config: &LoaderConfig,
    order: &[usize],
    epoch: u64,
    total: usize,
    state: &Shared,
) {
    loop {
        let index = {
            let mut q = state.lock();
            while !q.cancelled
                && q.next_claim < total
                && q.next_claim >= q.next_yield + config.prefetch.max(1)
            {
                q = state.wait(q);
            }
            if q.cancelled || q.next_claim >= total {
                return;
            }
            q.next_claim += 1;
            q.next_claim - 1
        };
        let batch = batch_or_error(samples, config, order, epoch, index);
        let mut q = state.lock();
        q.ready.insert(index, batch);
        state.changed.notify_all();
    }
}

/// The batches of one epoch, in order. Dropping it stops the workers.
pub struct EpochBatches {
    loader: BatchLoader,
    order: Arc<Vec<usize>>,
    epoch: u64,
    total: usize,
    state: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
}

impl EpochBatches {
    /// Batches in the whole epoch (including any skipped at the start).
    pub fn total(&self) -> usize {
        self.total
    }
}

impl Iterator for EpochBatches {
    type Item = Result<Batch>;

    fn next(&mut self) -> Option<Result<Batch>> {
        if self.workers.is_empty() {
            let mut q = self.state.lock();
            if q.next_yield >= self.total {
                return None;
            }
            let index = q.next_yield;
            q.next_yield += 1;
            drop(q);
            let l = &self.loader;
            return Some(batch_or_error(
                &l.samples,
                &l.config,
                &self.order,
                self.epoch,
                index,
            ));
        }
        let mut q = self.state.lock();
        if q.next_yield >= self.total {
            return None;
        }
        loop {
            let index = q.next_yield;
            if let Some(batch) = q.ready.remove(&index) {
                q.next_yield += 1;
                self.state.changed.notify_all();
                return Some(batch);
            }
            q = self.state.wait(q);
        }
    }
}

impl Drop for EpochBatches {
    fn drop(&mut self) {
        if let Ok(mut q) = self.state.queue.lock() {
            q.cancelled = true;
        }
        self.state.changed.notify_all();
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}
