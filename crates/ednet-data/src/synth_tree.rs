//! Writing synthetic scenes as exact Scene Flow, KITTI, Middlebury 2014 and ETH3D trees.

use std::path::{Path, PathBuf};

use crate::dataset::KittiYear;
use crate::disparity::{write_disparity, write_kitti_disparity};
use crate::error::{DataError, Result};
use crate::image_io::{RgbImage, write_rgb_png};
use crate::seed::mix_seed;
use crate::synth::{SyntheticPair, final_pass, render_pair, sparse_ground_truth};

/// Which dataset layout a synthetic tree imitates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SynthLayout {
    /// Scene Flow (FlyingThings3D + Monkaa + Driving), both passes, PFM ground truth.
    SceneFlow,
    /// KITTI 2012 (`colored_0/1`, `disp_occ`, `disp_noc`).
    Kitti2012,
    /// KITTI 2015 (`image_2/3`, `disp_occ_0`, `disp_noc_0`, `obj_map`).
    Kitti2015,
    /// Middlebury 2014 at half resolution (`trainingH/<Scene>/`, `testH/<Scene>/`).
    Middlebury,
    /// ETH3D two-view (`two_view_training`, `two_view_training_gt`, `two_view_test`).
    Eth3d,
}

ednet_cli::value_enum!(SynthLayout);

impl SynthLayout {
    /// Every layout.
    pub const ALL: [SynthLayout; 5] = [
        SynthLayout::SceneFlow,
        SynthLayout::Kitti2012,
        SynthLayout::Kitti2015,
        SynthLayout::Middlebury,
        SynthLayout::Eth3d,
    ];

    /// The layout's name on command lines.
    pub fn name(self) -> &'static str {
        match self {
            SynthLayout::SceneFlow => "sceneflow",
            SynthLayout::Kitti2012 => "kitti2012",
            SynthLayout::Kitti2015 => "kitti2015",
            SynthLayout::Middlebury => "middlebury",
            SynthLayout::Eth3d => "eth3d",
        }
    }
}

/// What to generate.
#[derive(Debug, Clone)]
pub struct SynthRequest {
    /// Layout of the tree.
    pub layout: SynthLayout,
    /// Output root.
    pub out: PathBuf,
    /// Number of pairs (see [`write_tree`] for how they are distributed).
    pub pairs: usize,
    /// Image height.
    pub height: usize,
    /// Image width.
    pub width: usize,
    /// Seed; the same request always writes byte-identical files.
    pub seed: u64,
}

/// Files written by [`write_tree`], relative to the output root.
#[derive(Debug, Clone, Default)]
pub struct SynthReport {
    /// Number of training pairs written.
    pub train_pairs: usize,
    /// Number of test pairs written.
    pub test_pairs: usize,
    /// Every file written.
    pub files: Vec<PathBuf>,
}

/// Writes a synthetic dataset tree.
///
/// Scene Flow: `pairs` pairs, one in five (at least one) in FlyingThings3D `TEST`, the
/// others spread round-robin over FlyingThings3D `TRAIN`, Monkaa and Driving, in both
/// `frames_cleanpass` and `frames_finalpass` with PFM disparities. KITTI: `pairs` training
/// pairs (sparse `occ` / `noc` ground truth) and `pairs` test pairs. Middlebury and ETH3D:
/// `pairs` training scenes (PFM ground truth, `inf` in the top eighth of the rows as
/// "unknown", `mask0nocc.png` 255 / 128 / 0 for non-occluded / occluded / unknown) and
/// `pairs` test scenes, each with a `calib.txt`.
pub fn write_tree(req: &SynthRequest) -> Result<SynthReport> {
    if req.pairs == 0 || req.height < 8 || req.width < 8 {
        return Err(DataError::Invalid(format!(
            "synthetic tree needs at least one pair of at least 8 x 8 pixels (asked {} pairs of {} x {})",
            req.pairs, req.height, req.width
        )));
    }
    let mut report = SynthReport::default();
    match req.layout {
        SynthLayout::SceneFlow => write_sceneflow(req, &mut report)?,
        SynthLayout::Kitti2012 => write_kitti(req, KittiYear::K2012, &mut report)?,
        SynthLayout::Kitti2015 => write_kitti(req, KittiYear::K2015, &mut report)?,
        SynthLayout::Middlebury => write_scene_folders(
            req,
            [("trainingH", "trainingH", "Scene"), ("testH", "", "Scene")],
            &mut report,
        )?,
        SynthLayout::Eth3d => write_scene_folders(
            req,
            [
                ("two_view_training", "two_view_training_gt", "scene_"),
                ("two_view_test", "", "scene_"),
            ],
            &mut report,
        )?,
    }
    Ok(report)
}

/// Where Scene Flow pair `i` of `pairs` goes: one pair in five (and the last pair of a tree
/// with fewer than five) is a FlyingThings3D `TEST` pair.
fn is_sceneflow_test(i: usize, pairs: usize) -> bool {
    i % 5 == 4 || (pairs < 5 && i == pairs - 1)
}

/// Subset, folder below the pass (or `disparity`) folder, and file stem of the `t`-th test
/// or `j`-th training pair.
fn sceneflow_location(index: usize, is_test: bool) -> (&'static str, String, String) {
    let letter = |seq: usize| ["A", "B", "C"][seq % 3];
    if is_test {
        let seq = index / 10;
        let folder = format!("TEST/{}/{seq:04}", letter(seq));
        return ("FlyingThings3D", folder, format!("{:04}", 6 + index % 10));
    }
    let k = index / 3;
    match index % 3 {
        0 => {
            let seq = k / 10;
            let folder = format!("TRAIN/{}/{seq:04}", letter(seq));
            ("FlyingThings3D", folder, format!("{:04}", 6 + k % 10))
        }
        1 => (
            "Monkaa",
            format!("synthetic_scene_{:02}", k / 20),
            format!("{:04}", k % 20),
        ),
        _ => {
            let focal = ["15mm_focallength", "35mm_focallength"][k % 2];
            let direction = ["scene_forwards", "scene_backwards"][(k / 2) % 2];
            let speed = ["fast", "slow"][(k / 4) % 2];
            (
                "Driving",
                format!("{focal}/{direction}/{speed}"),
                format!("{:04}", 1 + k / 8),
            )
        }
    }
}

fn write_rgb(root: &Path, rel: String, image: &RgbImage, report: &mut SynthReport) -> Result<()> {
    write_rgb_png(root.join(&rel), image)?;
    report.files.push(rel.into());
    Ok(())
}

fn render(req: &SynthRequest, kind: u64, i: usize) -> SyntheticPair {
    render_pair(mix_seed(&[req.seed, kind, i as u64]), req.width, req.height)
}

fn write_sceneflow(req: &SynthRequest, report: &mut SynthReport) -> Result<()> {
    for i in 0..req.pairs {
        let pair = render(req, 1, i);
        let is_test = is_sceneflow_test(i, req.pairs);
        let index = if is_test {
            report.test_pairs
        } else {
            report.train_pairs
        };
        let (subset, folder, stem) = sceneflow_location(index, is_test);
        let views = [
            ("frames_cleanpass", pair.left.clone(), pair.right.clone()),
            (
                "frames_finalpass",
                final_pass(&pair.left),
                final_pass(&pair.right),
            ),
        ];
        for (pass, left, right) in views {
            write_rgb(
                &req.out,
                format!("{subset}/{pass}/{folder}/left/{stem}.png"),
                &left,
                report,
            )?;
            write_rgb(
                &req.out,
                format!("{subset}/{pass}/{folder}/right/{stem}.png"),
                &right,
                report,
            )?;
        }
        let rel = format!("{subset}/disparity/{folder}/left/{stem}.pfm");
        write_disparity(req.out.join(&rel), &pair.disparity)?;
        report.files.push(rel.into());
        if is_test {
            report.test_pairs += 1;
        } else {
            report.train_pairs += 1;
        }
    }
    Ok(())
}

fn write_kitti(req: &SynthRequest, year: KittiYear, report: &mut SynthReport) -> Result<()> {
    let (left_dir, right_dir, occ_dir, noc_dir) = match year {
        KittiYear::K2012 => ("colored_0", "colored_1", "disp_occ", "disp_noc"),
        KittiYear::K2015 => ("image_2", "image_3", "disp_occ_0", "disp_noc_0"),
    };
    for (base, kind) in [("training", 2u64), ("testing", 3u64)] {
        for i in 0..req.pairs {
            let pair = render(req, kind, i);
            let name = format!("{i:06}_10.png");
            write_rgb(
                &req.out,
                format!("{base}/{left_dir}/{name}"),
                &pair.left,
                report,
            )?;
            write_rgb(
                &req.out,
                format!("{base}/{right_dir}/{name}"),
                &pair.right,
                report,
            )?;
            if base == "testing" {
                report.test_pairs += 1;
                continue;
            }
            let gt_seed = mix_seed(&[req.seed, kind, i as u64, 0x97]);
            for (dir, noc) in [(occ_dir, false), (noc_dir, true)] {
                let rel = format!("{base}/{dir}/{name}");
                write_kitti_disparity(
                    req.out.join(&rel),
                    &sparse_ground_truth(&pair, gt_seed, noc),
                )?;
                report.files.push(rel.into());
            }
            if year == KittiYear::K2015 {
                // Foreground objects are every layer in front of the background.
                let gray = pair.layer.clone();
                let rel = format!("{base}/obj_map/{name}");
                write_gray_png(req, rel, gray, report)?;
            }
            report.train_pairs += 1;
        }
    }
    Ok(())
}

fn write_file(root: &Path, rel: String, bytes: &[u8], report: &mut SynthReport) -> Result<()> {
    crate::fs::write_file_atomically(&root.join(&rel), bytes)?;
    report.files.push(rel.into());
    Ok(())
}

/// Writes a `req.width x req.height` 8-bit greyscale PNG (object maps, occlusion masks).
fn write_gray_png(
    req: &SynthRequest,
    rel: String,
    values: Vec<u8>,
    report: &mut SynthReport,
) -> Result<()> {
    let png = image::GrayImage::from_raw(req.width as u32, req.height as u32, values)
        .expect("a map of the image's size");
    let mut bytes = Vec::new();
    png.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| DataError::Invalid(format!("PNG encoding failed: {e}")))?;
    write_file(&req.out, rel, &bytes, report)
}

/// A Middlebury-style `calib.txt` for a `width x height` pair.
fn calib_text(width: usize, height: usize) -> String {
    let f = width as f32;
    let (cx, cy) = (width as f32 / 2.0, height as f32 / 2.0);
    format!(
        "cam0=[{f} 0 {cx}; 0 {f} {cy}; 0 0 1]\ncam1=[{f} 0 {cx}; 0 {f} {cy}; 0 0 1]\n\
         doffs=0\nbaseline=100\nwidth={width}\nheight={height}\nndisp=64\nvmin=0\nvmax=64\n"
    )
}

/// Middlebury / ETH3D trees: `[(training image folder, its ground-truth folder, scene
/// prefix), (test image folder, "", prefix)]`.
fn write_scene_folders(
    req: &SynthRequest,
    folders: [(&str, &str, &str); 2],
    report: &mut SynthReport,
) -> Result<()> {
    let (w, h) = (req.width, req.height);
    for (kind, (images, gt, prefix)) in [4u64, 5].into_iter().zip(folders) {
        for i in 0..req.pairs {
            let pair = render(req, kind, i);
            let scene = format!("{prefix}{i:02}");
            write_rgb(
                &req.out,
                format!("{images}/{scene}/im0.png"),
                &pair.left,
                report,
            )?;
            write_rgb(
                &req.out,
                format!("{images}/{scene}/im1.png"),
                &pair.right,
                report,
            )?;
            let calib = calib_text(w, h);
            write_file(
                &req.out,
                format!("{images}/{scene}/calib.txt"),
                calib.as_bytes(),
                report,
            )?;
            if gt.is_empty() {
                report.test_pairs += 1;
                continue;
            }
            let unknown = |i: usize| i / w < h / 8;
            let mut disparity = pair.disparity.clone();
            for (j, d) in disparity.data.iter_mut().enumerate() {
                if unknown(j) {
                    *d = f32::INFINITY;
                }
            }
            let rel = format!("{gt}/{scene}/disp0GT.pfm");
            write_disparity(req.out.join(&rel), &disparity)?;
            report.files.push(rel.into());
            let mask: Vec<u8> = (0..w * h)
                .map(|j| match (unknown(j), pair.occluded[j]) {
                    (true, _) => 0,
                    (false, true) => 128,
                    (false, false) => 255,
                })
                .collect();
            let png = image::GrayImage::from_raw(w as u32, h as u32, mask)
                .expect("mask matches the image size");
            let mut bytes = Vec::new();
            png.write_to(
                &mut std::io::Cursor::new(&mut bytes),
                image::ImageFormat::Png,
            )
            .map_err(|e| DataError::Invalid(format!("PNG encoding failed: {e}")))?;
            write_file(
                &req.out,
                format!("{gt}/{scene}/mask0nocc.png"),
                &bytes,
                report,
            )?;
            report.train_pairs += 1;
        }
    }
    Ok(())
}
