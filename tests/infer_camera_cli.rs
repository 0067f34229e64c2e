//! `ednet-infer` for a user's own camera: the three calibration forms, depth maps and point
//! clouds recomputed here from the written disparity, the left-right check's mask recomputed
//! from the two written disparities, the rectification warning, and the errors.

use std::path::{Path, PathBuf};
use std::process::Output;

use ednet_data::augment::geometry::shift_rows;
use ednet_data::disparity::read_disparity;
use ednet_data::image_io::{read_gray8_png, read_rgb, write_rgb_png};

use crate::infer_cli::{infer, setup};

const MIDDLEBURY: &str = "cam0=[3997.684 0 61.5; 0 3997.684 30.25; 0 0 1]
cam1=[3997.684 0 192.6; 0 3997.684 30.25; 0 0 1]
doffs=131.111
baseline=193.001
width=128
height=64
";

const KITTI_RAW: &str = "calib_time: 09-Jan-2012 13:57:47
S_02: 1.392000e+03 5.120000e+02
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+01 4.485728e+01 0.000000e+00 7.215377e+02 3.128540e+01 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+01 -3.395242e+02 0.000000e+00 7.215377e+02 3.128540e+01 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
";

const KITTI_OBJECT: &str = "P0: 7.215377e+02 0.000000e+00 6.095593e+01 0.000000e+00 0.000000e+00 7.215377e+02 3.128540e+01 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
P1: 7.215377e+02 0.000000e+00 6.095593e+01 -3.875744e+02 0.000000e+00 7.215377e+02 3.128540e+01 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
P2: 7.215377e+02 0.000000e+00 6.095593e+01 4.485728e+01 0.000000e+00 7.215377e+02 3.128540e+01 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
P3: 7.215377e+02 0.000000e+00 6.095593e+01 -3.395242e+02 0.000000e+00 7.215377e+02 3.128540e+01 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
R0_rect: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
";

/// The numbers each file holds, as this test reads them: focal, cx, cy, baseline, doffs,
/// millimetres per baseline unit.
struct Camera {
    f: f64,
    cx: f64,
    cy: f64,
    b: f64,
    doffs: f64,
    mm: f64,
}

fn kitti_camera() -> Camera {
    Camera {
        f: 721.5377,
        cx: 60.95593,
        cy: 31.2854,
        b: (44.85728 + 339.5242) / 721.5377,
        doffs: 0.0,
        mm: 1000.0,
    }
}

/// A binary little-endian PLY of `x y z` floats and `red green blue` bytes, read without
/// the writer's code: its vertices in file order.
fn read_ply(path: &Path) -> Vec<([f32; 3], [u8; 3])> {
    let bytes = std::fs::read(path).unwrap();
    let end = b"end_header\n";
    let body = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
    let header = std::str::from_utf8(&bytes[..body]).unwrap();
    let lines: Vec<&str> = header
        .lines()
        .filter(|l| !l.starts_with("comment"))
        .collect();
    let count: usize = lines[2]
        .strip_prefix("element vertex ")
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(
        lines,
        [
            "ply",
            "format binary_little_endian 1.0",
            &format!("element vertex {count}"),
            "property float x",
            "property float y",
            "property float z",
            "property uchar red",
            "property uchar green",
            "property uchar blue",
            "end_header",
        ]
    );
    let records = &bytes[body..];
    assert_eq!(records.len(), count * 15, "15 bytes per vertex");
    records
        .chunks_exact(15)
        .map(|r| {
            let f = |k: usize| f32::from_le_bytes(r[k * 4..k * 4 + 4].try_into().unwrap());
            ([f(0), f(1), f(2)], [r[12], r[13], r[14]])
        })
        .collect()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-5 * b.abs().max(1e-3)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `ednet-infer` on one pair, on 2 threads, with `extra` arguments.
fn infer_pair(weights: &str, (left, right): (&str, &str), out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "--weights",
        weights,
        "--left",
        left,
        "--right",
        right,
        "--out",
        s(out),
        "--threads",
        "2",
    ];
    args.extend_from_slice(extra);
    infer(&args)
}

#[test]
fn point_clouds_and_depth_maps_follow_each_calibration_form() {
    let dir = tempfile::tempdir().unwrap();
    let (weights, left, right) = setup(dir.path(), 64, 128);
    let middlebury = Camera {
        f: 3997.684,
        cx: 61.5,
        cy: 30.25,
        b: 193.001,
        doffs: 131.111,
        mm: 1.0,
    };
    let forms = [
        ("middlebury", MIDDLEBURY, middlebury),
        ("kitti-raw", KITTI_RAW, kitti_camera()),
        ("kitti-object", KITTI_OBJECT, kitti_camera()),
    ];
    let image = read_rgb(&left).unwrap();
    for (name, text, camera) in forms {
        let calib = dir.path().join(format!("{name}.txt"));
        std::fs::write(&calib, text).unwrap();
        let prefix = dir.path().join(name);
        let json = dir.path().join(format!("{name}.json"));
        let o = infer_pair(
            &weights,
            (&left, &right),
            &prefix,
            &["--calib", s(&calib), "--depth", "--ply", "--json", s(&json)],
        );
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let disparity = read_disparity(dir.path().join(format!("{name}.pfm"))).unwrap();
        let depth = read_disparity(dir.path().join(format!("{name}-depth.pfm"))).unwrap();
        let depth_png = read_disparity(dir.path().join(format!("{name}-depth.png"))).unwrap();
        let points = read_ply(&dir.path().join(format!("{name}.ply")));
        let mut expected_points = Vec::new();
        for (i, &d) in disparity.data.iter().enumerate() {
            let (u, v) = ((i % 128) as f64, (i / 128) as f64);
            let shifted = f64::from(d) + camera.doffs;
            if shifted <= 0.0 {
                assert_eq!(depth.data[i], f32::INFINITY, "{name}: pixel {i}");
                assert_eq!(depth_png.data[i], 0.0, "{name}: pixel {i}");
                continue;
            }
            let z = camera.f * camera.b / shifted;
            assert!(close(f64::from(depth.data[i]), z), "{name}: pixel {i}");
            // The PNG decoder divides by 256: times 256 is the stored millimetre value.
            let mm = (z * camera.mm).round();
            let stored = f64::from(depth_png.data[i]) * 256.0;
            let expected_mm = if (1.0..=65535.0).contains(&mm) {
                mm
            } else {
                0.0
            };
            assert!(
                (stored - expected_mm).abs() <= 1.0,
                "{name}: {stored} vs {expected_mm}"
            );
            let colour = &image.data[i * 3..i * 3 + 3];
            let point = [
                (u - camera.cx) * z / camera.f,
                (v - camera.cy) * z / camera.f,
                z,
            ];
            expected_points.push((point, [colour[0], colour[1], colour[2]]));
        }
        assert!(!expected_points.is_empty(), "{name}: no valid pixel");
        assert_eq!(points.len(), expected_points.len(), "{name}: point count");
        for ((got, got_colour), (expected, colour)) in points.iter().zip(&expected_points) {
            for k in 0..3 {
                assert!(
                    close(f64::from(got[k]), expected[k]),
                    "{name}: {got:?} vs {expected:?}"
                );
            }
            assert_eq!(got_colour, colour);
        }
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(
            report["pairs"][0]["points"].as_u64(),
            Some(points.len() as u64)
        );
        assert!(report["pairs"][0]["vertical_offset_px"].is_number());
    }
}

#[test]
fn the_confidence_mask_is_the_check_of_the_two_written_disparities() {
    let dir = tempfile::tempdir().unwrap();
    let (weights, left, right) = setup(dir.path(), 64, 128);
    let prefix = dir.path().join("pair");
    let o = infer_pair(
        &weights,
        (&left, &right),
        &prefix,
        &[
            "--lr-check",
            "1.5",
            "--focal",
            "700",
            "--baseline",
            "0.5",
            "--ply",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let left_d = read_disparity(dir.path().join("pair.pfm")).unwrap();
    let right_d = read_disparity(dir.path().join("pair-right.pfm")).unwrap();
    let (w, h, mask) = read_gray8_png(dir.path().join("pair-confidence.png")).unwrap();
    assert_eq!((w, h), (128, 64));
    let mut consistent = 0;
    for v in 0..64 {
        for u in 0..128 {
            let d = left_d.data[v * 128 + u];
            let matched = u as i64 - d.round() as i64;
            let expected = (0..128).contains(&matched)
                && (d - right_d.data[v * 128 + matched as usize]).abs() <= 1.5;
            assert_eq!(
                mask[v * 128 + u],
                if expected { 255 } else { 0 },
                "({u}, {v})"
            );
            consistent += usize::from(expected);
        }
    }
    // Inconsistent pixels are left out of the cloud (every disparity here is >= 0, so every
    // consistent pixel with d > 0 has a depth).
    let with_depth = (0..64 * 128)
        .filter(|&i| mask[i] == 255 && left_d.data[i] > 0.0)
        .count();
    assert!(with_depth <= consistent);
    assert_eq!(read_ply(&dir.path().join("pair.ply")).len(), with_depth);
}

/// A real pair (CREStereo's test pair, see `tests/fixtures/real-pair/README.md`): quiet as it
/// is, a warning naming the pair and the offset with its right view 3 rows lower.
#[test]
fn a_pair_that_is_not_rectified_is_warned_about() {
    let dir = tempfile::tempdir().unwrap();
    let (weights, _, _) = setup(dir.path(), 64, 64);
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/real-pair");
    let (left, right) = (fixtures.join("left.png"), fixtures.join("right.png"));
    let shifted = dir.path().join("right-shifted.png");
    let mut moved = read_rgb(&right).unwrap();
    shift_rows(&mut moved, 3);
    write_rgb_png(&shifted, &moved).unwrap();
    let run = |right: &PathBuf| {
        let json = dir.path().join("report.json");
        let o = infer_pair(
            &weights,
            (s(&left), s(right)),
            &dir.path().join("p"),
            &["--json", s(&json)],
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let offset = report["pairs"][0]["vertical_offset_px"].as_f64().unwrap();
        (String::from_utf8_lossy(&o.stderr).to_string(), offset)
    };
    let (quiet, offset) = run(&right);
    assert!(!quiet.contains("warning"), "{quiet}");
    assert!(offset.abs() < 0.5, "{offset}");
    let (warned, offset) = run(&shifted);
    assert!((offset - 3.0).abs() < 0.5, "{offset}");
    assert!(
        warned.contains("warning")
            && warned.contains("right-shifted.png")
            && warned.contains(&format!("{offset:+.1} rows apart")),
        "{warned}"
    );
}

#[test]
fn bad_camera_arguments_are_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let (weights, left, right) = setup(dir.path(), 64, 64);
    let bad_calib = dir.path().join("calib.txt");
    std::fs::write(
        &bad_calib,
        MIDDLEBURY.replace("baseline=193.001", "baseline=abc"),
    )
    .unwrap();
    let out = dir.path().join("out/p");
    let base = [
        "--weights",
        &weights,
        "--left",
        &left,
        "--right",
        &right,
        "--out",
        s(&out),
    ];
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["--calib", s(&bad_calib), "--depth"],
            "calib.txt, line 4: baseline",
        ),
        (vec!["--lr-check", "0"], "must be a positive number"),
        (vec!["--lr-check=-1"], "must be a positive number"),
        (vec!["--depth"], "need the camera"),
        (
            vec!["--focal", "700", "--baseline=-0.5", "--ply"],
            "baseline is -0.5",
        ),
        (
            vec!["--calib", "no-such-calib.txt", "--ply"],
            "no-such-calib.txt",
        ),
    ];
    for (extra, expected) in cases {
        let args: Vec<&str> = base.iter().copied().chain(extra).collect();
        let o = infer(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(expected), "{args:?}: {err}");
        assert!(!dir.path().join("out").exists(), "{args:?} wrote files");
    }
    // A PLY path that cannot be written (a folder of that name): an error naming it, and no
    // temporary file left beside it.
    std::fs::create_dir_all(dir.path().join("out/p.ply")).unwrap();
    let args: Vec<&str> = base
        .iter()
        .copied()
        .chain(["--focal", "700", "--baseline", "0.5", "--ply"])
        .collect();
    let o = infer(&args);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("p.ply"), "{err}");
    let leftovers: Vec<_> = std::fs::read_dir(dir.path().join("out"))
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// Folders of pairs take one calibration for all: each pair gets its depth maps and its
/// cloud (every pixel with `d + doffs > 0`, at its own size), and the JSON reports each.
#[test]
fn one_calibration_serves_every_pair_of_a_folder() {
    let dir = tempfile::tempdir().unwrap();
    let (weights, _, _) = setup(dir.path(), 64, 64);
    for (name, (h, w), seed) in [("a.png", (64, 96), 1), ("b.png", (70, 64), 2)] {
        let pair = ednet_data::synth::render_pair(seed, w, h);
        write_rgb_png(dir.path().join("left").join(name), &pair.left).unwrap();
        write_rgb_png(dir.path().join("right").join(name), &pair.right).unwrap();
    }
    let calib = dir.path().join("calib.txt");
    std::fs::write(&calib, MIDDLEBURY).unwrap();
    let (out, json) = (dir.path().join("out"), dir.path().join("report.json"));
    let o = infer_pair(
        &weights,
        (s(&dir.path().join("left")), s(&dir.path().join("right"))),
        &out,
        &["--calib", s(&calib), "--depth", "--ply", "--json", s(&json)],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for (k, (stem, size)) in [("a", (96, 64)), ("b", (64, 70))].into_iter().enumerate() {
        let disparity = read_disparity(out.join(format!("{stem}.pfm"))).unwrap();
        let depth = read_disparity(out.join(format!("{stem}-depth.pfm"))).unwrap();
        assert_eq!((depth.width, depth.height), size);
        let with_depth = disparity
            .data
            .iter()
            .filter(|&&d| d + 131.111 > 0.0)
            .count();
        let points = read_ply(&out.join(format!("{stem}.ply"))).len();
        assert_eq!(points, with_depth, "{stem}");
        assert_eq!(report["pairs"][k]["points"].as_u64(), Some(points as u64));
    }
}
