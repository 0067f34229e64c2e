//! `scripts/ablation.sh` end to end on the shipped tiny dataset: every variant trains for
//! one step, is evaluated, and gets its row in the Markdown Table I, which gathers the
//! variants of earlier calls too; a call on an existing run resumes it instead of starting
//! over.

use std::path::{Path, PathBuf};
use std::process::Command;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

#[test]
fn the_ablation_script_trains_evaluates_and_tabulates_every_variant() {
    let bin = Path::new(env!("CARGO_BIN_EXE_ednet-train"))
        .parent()
        .unwrap()
        .to_path_buf();
    assert!(
        bin.join("ednet-eval").is_file(),
        "ednet-eval is built next to ednet-train by `cargo test --workspace`"
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ablation");
    let tiny = workspace().join("datasets/tiny-sceneflow");
    let run = |variants: &str, max_steps: usize| {
        Command::new("bash")
            .arg(workspace().join("scripts/ablation.sh"))
            .args(["--out", out.to_str().unwrap(), "--variants", variants, "--"])
            .args([
                "--set",
                &format!("dataset.root={:?}", tiny.display().to_string()),
            ])
            .args(["--set", &format!("train.max_steps={max_steps}")])
            .args([
                "--set",
                "train.crop=[64, 128]",
                "--set",
                "train.batch_size=1",
            ])
            .args([
                "--set",
                "train.threads=2",
                "--set",
                "checkpoint.keep_last=0",
            ])
            .arg("--quiet")
            .env("EDNET_BIN", &bin)
            .output()
            .expect("bash runs")
    };
    // One call per variant, each run's checkpoints (~0.9 GB) removed once it is evaluated
    // but the first one's, which the resumption below needs: six at once would hold 5 GB of
    // a CI machine's disk.
    let mut last_stdout = String::new();
    for variant in ["nrs", "nrco", "nr", "na", "ns", "f"] {
        let o = run(variant, 1);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{variant}: {stderr}");
        if variant != "nrs" {
            std::fs::remove_dir_all(out.join(variant).join("checkpoints")).unwrap();
        }
        last_stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    }
    let table = std::fs::read_to_string(out.join("table1.md")).unwrap();
    assert_eq!(last_stdout.lines().last(), table.lines().last());
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(
        lines[0],
        "| variant | EPE (px) | >1px (%) | >3px (%) | images |"
    );
    assert_eq!(lines.len(), 2 + 6, "{table}");
    for (line, name) in lines[2..]
        .iter()
        .zip(["NRS", "NRCo", "NR", "NA", "NS", "F"])
    {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        assert_eq!(cells[1], format!("EDNet-{name}"), "{line}");
        let epe: f64 = cells[2].parse().unwrap_or_else(|_| panic!("{line}"));
        assert!(epe.is_finite() && epe > 0.0, "{line}");
        // The row is the variant's own evaluation.
        let v = name.to_ascii_lowercase();
        let eval: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(&v).join("eval.json")).unwrap())
                .unwrap();
        assert_eq!(
            cells[2],
            format!("{:.3}", eval["epe"].as_f64().unwrap()),
            "{line}"
        );
        let recorded = std::fs::read_to_string(out.join(&v).join("config.toml")).unwrap();
        assert!(
            recorded.contains(&format!("variant = \"{name}\"")),
            "{recorded}"
        );
    }
    // A second call resumes an existing run (one more step) rather than refusing or
    // restarting it.
    let o = run("nrs", 2);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert_eq!(stderr.matches("resuming").count(), 1, "{stderr}");
    let log = std::fs::read_to_string(out.join("nrs/metrics.jsonl")).unwrap();
    assert!(log.contains("\"step\":2"), "{log}");
}
