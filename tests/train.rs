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
    interrupt_then_resume("-INT");
}

/// SIGTERM (as `timeout` or a scheduler sends it) saves like Ctrl-C.
#[test]
fn sigterm_then_resume_loses_no_finished_step() {
    interrupt_then_resume("-TERM");
}

fn interrupt_then_resume(signal: &str) {
    let out = std::env::temp_dir().join(format!("rpin-train-test{signal}-{}", std::process::id()));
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
    let ok = Command::new("kill")
        .args([signal, &child.id().to_string()])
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

/// (step, loss) of every training record in a run's log.
fn train_losses(run: &Path) -> Vec<(u64, f64)> {
    std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|r| r["kind"] == "train")
        .map(|r| (r["step"].as_u64().unwrap(), r["loss"].as_f64().unwrap()))
        .collect()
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
    // An official `.pth` checkpoint starts a run of its architecture.
    let pth = format!(
        "{}/tests/fixtures/simb_seed0/checkpoint.pth",
        env!("CARGO_MANIFEST_DIR")
    );
    let mut full = base.to_vec();
    full[1] = "simb";
    let (ok, err) = run_train(
        &[
            &full[..],
            &["--out", &out(&dir.join("pth")), "--init", &pth],
        ]
        .concat(),
    );
    assert!(ok && err.contains("starting from the weights"), "{err}");
    // The same file cannot start a model of another architecture.
    let mut other = base.to_vec();
    other[1] = "simb";
    let (ok, err) =
        run_train(&[&other[..], &["--out", &out(&dir.join("c")), "--init", &w]].concat());
    assert!(!ok && err.contains("holds a 'simb-small' model"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_device_that_is_not_there_is_exit_2_before_any_file() {
    let dir = std::env::temp_dir().join(format!("rpin-train-dev-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.to_str().unwrap();
    let mut probes = vec![
        ("gpu", "unknown device"),
        ("wgpu:x", "index must be a number"),
    ];
    if !cfg!(feature = "wgpu") {
        probes.push(("wgpu", "no wgpu backend"));
    }
    probes.push((
        "wgpu:7",
        if cfg!(feature = "wgpu") {
            "wgpu"
        } else {
            "no wgpu backend"
        },
    ));
    for (dev, msg) in probes {
        let o = Command::new(env!("CARGO_BIN_EXE_train"))
            .args([
                "--config",
                "simb-small",
                "--steps",
                "1",
                "--out",
                out,
                "--device",
                dev,
            ])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "--device {dev}: {err}");
        assert!(err.contains(msg), "--device {dev}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "--device {dev}: {err}");
        assert!(!dir.exists(), "--device {dev} wrote {out}");
        let o = Command::new(env!("CARGO_BIN_EXE_rpin"))
            .args(["bench", "train", "--config", "simb-small", "--device", dev])
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "rpin --device {dev}");
    }
}

/// `--stop-after` stops a run like Ctrl-C, and `--resume` continues it to the same losses as
/// an uninterrupted run.
#[test]
fn stopped_and_resumed_run_matches_an_uninterrupted_one() {
    let dir = std::env::temp_dir().join(format!("rpin-train-stop-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let base = [
        "--config",
        "simb-small",
        "--steps",
        "4",
        "--batch",
        "2",
        "--train-videos",
        "4",
        "--val-videos",
        "1",
        "--log-every",
        "1",
    ];
    let out = |n: &str| dir.join(n).to_str().unwrap().to_string();
    let (ok, err) = run_train(&[&base[..], &["--out", &out("full")]].concat());
    assert!(ok, "{err}");
    let o = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(base)
        .args([
            "--no-progress",
            "--eval-every",
            "0",
            "--out",
            &out("split"),
            "--stop-after",
            "2",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        checkpoint_step(&dir.join("split/checkpoint.safetensors")),
        2
    );
    // Records past the checkpoint, as a kill -9 between logging and saving leaves them (the
    // last one cut short): the resumed run logs those steps again, once.
    let log = dir.join("split/log.jsonl");
    let mut text = std::fs::read_to_string(&log).unwrap();
    text += "{\"kind\":\"train\",\"step\":3,\"loss\":9.0}\n{\"kind\":\"val\",\"step\":3,\"error_x1000\":1.0}\n{\"kind\":\"train\",\"st";
    std::fs::write(&log, text).unwrap();
    let (ok, err) = run_train(&[&base[..], &["--out", &out("split"), "--resume"]].concat());
    assert!(ok, "{err}");
    let records: Vec<serde_json::Value> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(records.iter().all(|r| r["kind"] == "train"), "{records:?}");
    let (a, b) = (
        train_losses(&dir.join("full")),
        train_losses(&dir.join("split")),
    );
    assert_eq!(a.len(), 4);
    assert_eq!(
        a.iter().map(|x| x.0).collect::<Vec<_>>(),
        b.iter().map(|x| x.0).collect::<Vec<_>>()
    );
    for ((s, x), (_, y)) in a.iter().zip(&b) {
        assert!((x - y).abs() <= 1e-5 * x.abs(), "step {s}: {x} vs {y}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Two single-threaded CPU replicas (`--devices cpu:2`) follow one device at the same global
/// batch. BatchNorm normalises each replica's half with its own statistics (as the official
/// `DataParallel` does), so the trajectories differ by more than rounding: by up to 2e-4
/// relative here, while the steps move the loss by over 1 %.
#[test]
fn two_cpu_replicas_follow_one_device() {
    let dir = std::env::temp_dir().join(format!("rpin-train-dp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let base = [
        "--config",
        "simb-small",
        "--steps",
        "3",
        "--batch",
        "16",
        "--train-videos",
        "4",
        "--val-videos",
        "1",
        "--log-every",
        "1",
        "--lr",
        "1e-3",
        "--warmup",
        "0",
    ];
    let out = |n: &str| dir.join(n).to_str().unwrap().to_string();
    let (ok, err) = run_train(&[&base[..], &["--out", &out("one")]].concat());
    assert!(ok, "{err}");
    let (ok, err) = run_train(&[&base[..], &["--out", &out("two"), "--devices", "cpu:2"]].concat());
    assert!(ok, "{err}");
    let losses = |run: &str| -> Vec<f64> {
        train_losses(&dir.join(run))
            .into_iter()
            .map(|r| r.1)
            .collect()
    };
    let (a, b) = (losses("one"), losses("two"));
    assert_eq!((a.len(), b.len()), (3, 3));
    // The steps change the loss by far more than the tolerance, so a replica that never
    // received the updated parameters would fail.
    assert!((a[2] - a[0]).abs() > 1e-2 * a[0].abs(), "{a:?}");
    for (s, (x, y)) in a.iter().zip(&b).enumerate() {
        eprintln!("step {}: one device {x}, two replicas {y}", s + 1);
        assert!(
            (x - y).abs() <= 1e-3 * x.abs(),
            "step {}: {x} vs {y}",
            s + 1
        );
    }
    let (ok, err) =
        run_train(&[&base[..], &["--out", &out("bad"), "--devices", "cpu:17"]].concat());
    assert!(!ok && err.contains("cannot be split"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A finished run is never overwritten: a second `train` into its folder is refused (exit 2,
/// nothing changed) unless `--resume`, and `--force` moves it aside instead of deleting it.
#[test]
fn an_existing_run_is_refused_or_moved_aside() {
    let dir = std::env::temp_dir().join(format!("rpin-train-exists-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("run");
    let args = [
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
        "--out",
        out.to_str().unwrap(),
    ];
    let (ok, err) = run_train(&args);
    assert!(ok, "{err}");
    let before = std::fs::read(out.join("checkpoint.safetensors")).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(args)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("holds a run"), "{err}");
    assert_eq!(
        std::fs::read(out.join("checkpoint.safetensors")).unwrap(),
        before
    );
    let (ok, err) = run_train(&[&args[..], &["--force"]].concat());
    assert!(ok && err.contains("moved the old run"), "{err}");
    let moved: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("run.old-"))
        .collect();
    assert_eq!(moved.len(), 1);
    assert_eq!(
        std::fs::read(moved[0].path().join("checkpoint.safetensors")).unwrap(),
        before
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// An empty SimB training or validation set is bad input, refused before any file is made.
#[test]
fn empty_simb_sets_are_exit_2() {
    let dir = std::env::temp_dir().join(format!("rpin-train-empty-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    for flag in ["--train-videos", "--val-videos"] {
        let o = Command::new(env!("CARGO_BIN_EXE_train"))
            .args(["--config", "simb-small", "--steps", "1", flag, "0", "--out"])
            .arg(&dir)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flag} 0: {err}");
        assert!(err.contains("must be positive"), "{flag} 0: {err}");
        assert!(!dir.exists(), "{flag} 0 wrote {}", dir.display());
    }
}
