//! The `ednet-train` binary under interruption: Ctrl-C (SIGINT) checkpoints and exits with
//! 130 (sent to the process the trainer became when it restarted without glibc's thread
//! cache); SIGKILL in the middle of writing a checkpoint loses nothing but the steps after the
//! last complete one; `--resume` finishes either run with every step logged exactly once and
//! with the validation record and final weights (batch-norm running statistics included) of
//! a run that was never interrupted.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use ednet_train::checkpoint::{find, read_state};

use crate::run_files::eval_mode_state;

fn smoke_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/smoke.toml")
}

/// One epoch of 4 steps on 64 x 64 crops, a checkpoint after every step, one validation on
/// one pair at the end (glibc's allocator tunables left to the trainer).
fn start(run_dir: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_ednet-train"))
        .env_remove("GLIBC_TUNABLES")
        .arg("--config")
        .arg(smoke_config())
        .arg("--out")
        .arg(run_dir)
        .args(["--progress", "plain"])
        .args([
            "--set=train.epochs=1",
            "--set=train.crop=[64, 64]",
            "--set=validation.every_epochs=1",
            "--set=validation.max_images=1",
            "--set=validation.at_start=false",
            "--set=checkpoint.every_steps=1",
            "--set=checkpoint.keep_last=0",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

/// Polls until `ready` holds (or panics after two minutes).
fn wait_for(what: &str, ready: impl Fn() -> bool) {
    let start = Instant::now();
    while !ready() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "timed out: {what}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn step_numbers(run_dir: &Path) -> Vec<u64> {
    std::fs::read_to_string(run_dir.join("metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["step"].as_u64())
        .collect()
}

/// [`eval_mode_state`] of the run of [`start`] left to finish.
fn uninterrupted() -> &'static (Vec<String>, Vec<u8>) {
    static STATE: OnceLock<(Vec<String>, Vec<u8>)> = OnceLock::new();
    STATE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let status = start(dir.path()).wait().unwrap();
        assert!(status.success(), "the uninterrupted run failed: {status}");
        let state = eval_mode_state(dir.path());
        assert_eq!(state.0.len(), 1, "{:?}", state.0);
        state
    })
}

fn resume_to_the_end(run_dir: &Path) {
    let status = Command::new(env!("CARGO_BIN_EXE_ednet-train"))
        .arg("--resume")
        .arg(run_dir)
        .arg("--quiet")
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "resume failed: {status}");
    assert_eq!(step_numbers(run_dir), [1, 2, 3, 4]);
    let state = read_state(&run_dir.join("checkpoints/latest")).unwrap();
    assert_eq!((state.step, state.epoch_complete), (4, true));
    assert!(eval_mode_state(run_dir) == *uninterrupted());
}

#[test]
fn ctrl_c_checkpoints_and_exits_130() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = start(dir.path());
    wait_for("the first step", || !step_numbers(dir.path()).is_empty());
    let pid = child.id().to_string();
    // The trainer restarted itself, as the same process, without glibc's thread cache.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let environment = std::fs::read(format!("/proc/{pid}/environ")).unwrap();
        assert!(
            environment
                .split(|&b| b == 0)
                .any(|entry| entry == b"GLIBC_TUNABLES=glibc.malloc.tcache_count=0"),
            "{}",
            String::from_utf8_lossy(&environment)
        );
    }
    assert!(
        Command::new("kill")
            .args(["-INT", &pid])
            .status()
            .unwrap()
            .success()
    );
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{status}");
    let state = read_state(&dir.path().join("checkpoints/latest")).unwrap();
    assert!(state.step >= 1 && state.step < 4, "{state:?}");
    assert_eq!(step_numbers(dir.path()).len(), state.step);
    resume_to_the_end(dir.path());
}

#[test]
fn sigkill_while_writing_a_checkpoint_keeps_the_previous_one() {
    let dir = tempfile::tempdir().unwrap();
    let checkpoints = dir.path().join("checkpoints");
    let mut child = start(dir.path());
    // The second checkpoint is being built while the first is complete.
    wait_for("a checkpoint write after the first", || {
        checkpoints.join("latest").is_dir() && checkpoints.join(".latest.tmp").is_dir()
    });
    child.kill().unwrap();
    child.wait().unwrap();
    let complete = find(&checkpoints, "latest").expect("a complete checkpoint survives");
    let state = read_state(&complete).unwrap();
    assert!(state.step >= 1, "{state:?}");
    resume_to_the_end(dir.path());
}

/// `--backend` and `--threads` are typed and recorded in the run's configuration: a run
/// stopped at its first step has `train.threads = 1` in its `config.toml`, and an unknown
/// backend is refused before anything is written.
#[test]
fn backend_and_threads_arguments_reach_the_recorded_configuration() {
    let dir = tempfile::tempdir().unwrap();
    let bad = Command::new(env!("CARGO_BIN_EXE_ednet-train"))
        .arg("--config")
        .arg(smoke_config())
        .arg("--out")
        .arg(dir.path().join("bad"))
        .args(["--backend", "tpu"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("invalid value 'tpu' for '--backend"));
    assert!(!dir.path().join("bad").exists());

    let run_dir = dir.path().join("run");
    let o = Command::new(env!("CARGO_BIN_EXE_ednet-train"))
        .arg("--config")
        .arg(smoke_config())
        .arg("--out")
        .arg(&run_dir)
        .args(["--backend", "flex", "--threads", "1", "--progress", "quiet"])
        .args([
            "--set=train.max_steps=1",
            "--set=train.crop=[64, 64]",
            "--set=validation.at_start=false",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let recorded: toml::Table = std::fs::read_to_string(run_dir.join("config.toml"))
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(recorded["train"]["threads"].as_integer(), Some(1));
    assert_eq!(recorded["train"]["backend"].as_str(), Some("flex"));
}
