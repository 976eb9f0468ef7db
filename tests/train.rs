#![cfg(feature = "native")]
//! `train` survives SIGINT at any moment: `--resume` continues from the saved step.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn last_step(log: &Path) -> u64 {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["kind"] == "train")
        .filter_map(|v| v["step"].as_u64())
        .max()
        .unwrap_or(0)
}

fn checkpoint_step(path: &Path) -> u64 {
    let bytes = std::fs::read(path).unwrap();
    let (_, meta) = rpin::model::weights::read_safetensors(&bytes).unwrap();
    meta["step"].parse().unwrap()
}

#[test]
fn sigint_then_resume_loses_no_finished_step() {
    let out = std::env::temp_dir().join(format!("rpin-train-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let args = |resume: bool| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_train"));
        c.args([
            "--config",
            "simb-small",
            "--steps",
            "8",
            "--batch",
            "2",
            "--train-videos",
            "4",
            "--val-videos",
            "2",
            "--pred-size-train",
            "4",
            "--checkpoint-secs",
            "0",
            "--log-every",
            "1",
            "--eval-every",
            "0",
            "--no-progress",
            "--threads",
            "1",
            "--out",
        ])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null());
        if resume {
            c.arg("--resume");
        }
        c
    };
    let mut child = args(false).spawn().expect("train runs");
    let log = out.join("log.jsonl");
    let t0 = Instant::now();
    while last_step(&log) < 3 {
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "training made no progress"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // SIGINT, as Ctrl-C sends it.
    let ok = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    let status = child.wait().unwrap();
    let saved = checkpoint_step(&out.join("checkpoint.safetensors"));
    let logged = last_step(&log);
    eprintln!("interrupted: exit {status:?}, checkpoint at step {saved}, log at step {logged}");
    assert!(
        saved >= 3 && saved >= logged,
        "checkpoint {saved} behind finished step {logged}"
    );
    assert!(saved < 8 || status.success());

    let status = args(true).status().unwrap();
    assert!(status.success());
    assert_eq!(checkpoint_step(&out.join("checkpoint.safetensors")), 8);
    // Every step appears once after the resume point: none redone, none skipped.
    let steps: Vec<u64> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["kind"] == "train")
        .filter_map(|v| v["step"].as_u64())
        .collect();
    let after: Vec<u64> = steps.iter().copied().filter(|&s| s > saved).collect();
    assert_eq!(
        after,
        ((saved + 1)..=8).collect::<Vec<_>>(),
        "log {steps:?}"
    );
    assert!(out.join("model.safetensors").exists());
    let _ = std::fs::remove_dir_all(&out);
}

fn run_train(args: &[&str]) -> (bool, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(args)
        .args(["--no-progress", "--eval-every", "0"])
        .output()
        .unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn init_weights_start_the_run_and_the_wrong_architecture_is_refused() {
    let dir = std::env::temp_dir().join(format!("rpin-train-init-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let first = dir.join("a");
    let base = [
        "--config",
        "simb-small",
        "--steps",
        "1",
        "--batch",
        "2",
        "--train-videos",
        "2",
        "--val-videos",
        "1",
    ];
    let out = |d: &Path| d.to_str().unwrap().to_string();
    let (ok, err) = run_train(&[&base[..], &["--out", &out(&first)]].concat());
    assert!(ok, "{err}");
    let weights = first.join("model.safetensors");
    let w = out(&weights);
    let (ok, err) =
        run_train(&[&base[..], &["--out", &out(&dir.join("b")), "--init", &w]].concat());
    assert!(ok && err.contains("starting from the weights"), "{err}");
    // The same file cannot start a model of another architecture.
    let mut other = base.to_vec();
    other[1] = "simb";
    let (ok, err) =
        run_train(&[&other[..], &["--out", &out(&dir.join("c")), "--init", &w]].concat());
    assert!(!ok && err.contains("holds a 'simb-small' model"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
