#![cfg(feature = "native")]
//! The `train` binary: it survives SIGINT or SIGTERM at any moment and `--resume` continues from
//! the saved step; `--init`, devices, data-parallel replicas and existing runs. Bad flags (empty
//! sets among them) are probed in `tests/cli.rs`.

mod common;

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use common::{train, train_args, Bin, Scratch};

/// (step, loss) of every training record in a run's log (none while it does not exist yet);
/// a line cut short by a kill is left out.
fn train_records(log: &Path) -> Vec<(u64, f64)> {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|r| r["kind"] == "train")
        .filter_map(|r| Some((r["step"].as_u64()?, r["loss"].as_f64()?)))
        .collect()
}

fn last_step(log: &Path) -> u64 {
    train_records(log).iter().map(|r| r.0).max().unwrap_or(0)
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
    let dir = Scratch::new(&format!("train-test{signal}"));
    let out = dir.join("run");
    let args = |resume: bool| {
        let mut c = Bin::Train.command();
        c.args(train_args(&[
            "--steps",
            "8",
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
            "--out",
            out.to_str().unwrap(),
        ]))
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
    let ok = std::process::Command::new("kill")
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
    let steps: Vec<u64> = train_records(&log).iter().map(|r| r.0).collect();
    let after: Vec<u64> = steps.iter().copied().filter(|&s| s > saved).collect();
    assert_eq!(
        after,
        ((saved + 1)..=8).collect::<Vec<_>>(),
        "log {steps:?}"
    );
    assert!(out.join("model.safetensors").exists());
}

#[test]
fn init_weights_start_the_run_and_the_wrong_architecture_is_refused() {
    let dir = Scratch::new("train-init");
    let (ok, err) = train(&["--out", &dir.arg("a")]);
    assert!(ok, "{err}");
    let w = dir.arg("a/model.safetensors");
    let (ok, err) = train(&["--out", &dir.arg("b"), "--init", &w]);
    assert!(ok && err.contains("starting from the weights"), "{err}");
    // An official `.pth` checkpoint starts a run of its architecture.
    let pth = format!("{}/tests/fixtures/simb_seed0/checkpoint.pth", common::REPO);
    let (ok, err) = train(&["--config", "simb", "--out", &dir.arg("pth"), "--init", &pth]);
    assert!(ok && err.contains("starting from the weights"), "{err}");
    // The same file cannot start a model of another architecture.
    let (ok, err) = train(&["--config", "simb", "--out", &dir.arg("c"), "--init", &w]);
    assert!(!ok && err.contains("holds a 'simb-small' model"), "{err}");
}

#[test]
fn a_device_that_is_not_there_is_exit_2_before_any_file() {
    let dir = Scratch::new("train-dev");
    let out = dir.join("run");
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
        let o = Bin::Train.run(&train_args(&[
            "--out",
            out.to_str().unwrap(),
            "--device",
            dev,
        ]));
        let err = common::stderr(&o);
        assert_eq!(o.status.code(), Some(2), "--device {dev}: {err}");
        assert!(err.contains(msg), "--device {dev}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "--device {dev}: {err}");
        assert!(!out.exists(), "--device {dev} wrote {}", out.display());
        let o = Bin::Rpin.run(&["bench", "train", "--config", "simb-small", "--device", dev]);
        assert_eq!(o.status.code(), Some(2), "rpin --device {dev}");
    }
}

/// `--stop-after` stops a run like Ctrl-C, and `--resume` continues it to the same losses as
/// an uninterrupted run.
#[test]
fn stopped_and_resumed_run_matches_an_uninterrupted_one() {
    let dir = Scratch::new("train-stop");
    let run = |name: &str, extra: &[&str]| {
        let base = ["--steps", "4", "--train-videos", "4", "--log-every", "1"];
        let (ok, err) = train(&[&base[..], &["--out", &dir.arg(name)], extra].concat());
        assert!(ok, "{name}: {err}");
    };
    run("full", &[]);
    run("split", &["--stop-after", "2"]);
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
    run("split", &["--resume"]);
    let records: Vec<serde_json::Value> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(records.iter().all(|r| r["kind"] == "train"), "{records:?}");
    let (a, b) = (
        train_records(&dir.join("full/log.jsonl")),
        train_records(&log),
    );
    assert_eq!(a.len(), 4);
    assert_eq!(
        a.iter().map(|x| x.0).collect::<Vec<_>>(),
        b.iter().map(|x| x.0).collect::<Vec<_>>()
    );
    for ((s, x), (_, y)) in a.iter().zip(&b) {
        assert!((x - y).abs() <= 1e-5 * x.abs(), "step {s}: {x} vs {y}");
    }
}

/// Two single-threaded CPU replicas (`--devices cpu:2`, and `--threads 2`, which trains the same
/// way) follow one device at the same global batch: their BatchNorms share the whole batch's
/// statistics, so the losses agree to rounding while the steps move them by over 1 %, and the
/// running statistics after the first step (which a replica's own half of the batch would move
/// by percents) agree too.
#[test]
fn two_cpu_replicas_train_as_one_device() {
    let dir = Scratch::new("train-dp");
    let base = [
        "--batch",
        "16",
        "--train-videos",
        "4",
        "--log-every",
        "1",
        "--lr",
        "1e-3",
        "--warmup",
        "0",
    ];
    let run = |name: &str, steps: &str, extra: &[&str]| -> Vec<f64> {
        let out = dir.arg(name);
        let args = [&base[..], &["--steps", steps, "--out", &out], extra].concat();
        let (ok, err) = train(&args);
        assert!(ok, "{name}: {err}");
        let log = dir.join(name).join("log.jsonl");
        train_records(&log).into_iter().map(|r| r.1).collect()
    };
    let running_stats = |name: &str| -> Vec<(String, Vec<f32>)> {
        let bytes = std::fs::read(dir.join(name).join("model.safetensors")).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut out: Vec<(String, Vec<f32>)> = st
            .tensors()
            .into_iter()
            .filter(|(n, _)| n.contains("running_"))
            .map(|(n, v)| {
                let f = v.data().chunks_exact(4);
                (
                    n,
                    f.map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                        .collect(),
                )
            })
            .collect();
        out.sort_by(|a, b| a.0.cmp(&b.0));
        out
    };
    let a = run("one", "3", &["--threads", "1"]);
    // The steps change the loss by far more than the tolerance, so a replica that never
    // received the updated parameters would fail.
    assert!((a[2] - a[0]).abs() > 1e-2 * a[0].abs(), "{a:?}");
    run("one-step", "1", &["--threads", "1"]);
    let one_step = running_stats("one-step");
    assert!(
        !one_step.is_empty(),
        "the weights hold BatchNorm running statistics"
    );
    for (name, extra) in [
        ("two", ["--devices", "cpu:2"]),
        ("threads", ["--threads", "2"]),
    ] {
        let b = run(name, "3", &extra);
        assert_eq!((a.len(), b.len()), (3, 3));
        for (s, (x, y)) in a.iter().zip(&b).enumerate() {
            eprintln!("step {}: one device {x}, {name} {y}", s + 1);
            assert!(
                (x - y).abs() <= 1e-5 * x.abs(),
                "{name} step {}: {x} vs {y}",
                s + 1
            );
        }
        let stepped = format!("{name}-step");
        run(&stepped, "1", &extra);
        let theirs = running_stats(&stepped);
        assert_eq!(theirs.len(), one_step.len());
        for ((tensor, p), (_, q)) in one_step.iter().zip(&theirs) {
            for (p, q) in p.iter().zip(q) {
                assert!(
                    (p - q).abs() <= 1e-5 * (1.0 + p.abs()),
                    "{name}: {tensor} {p} vs {q}"
                );
            }
        }
    }
    let (ok, err) = train(
        &[
            &base[..],
            &["--out", &dir.arg("bad"), "--devices", "cpu:17"],
        ]
        .concat(),
    );
    assert!(!ok && err.contains("cannot be split"), "{err}");
}

/// A finished run is never overwritten: a second `train` into its folder is refused (exit 2,
/// nothing changed) unless `--resume`, and `--force` moves it aside instead of deleting it.
#[test]
fn an_existing_run_is_refused_or_moved_aside() {
    let dir = Scratch::new("train-exists");
    let out = dir.join("run");
    let args = ["--out", out.to_str().unwrap()];
    let (ok, err) = train(&args);
    assert!(ok, "{err}");
    let before = std::fs::read(out.join("checkpoint.safetensors")).unwrap();
    let o = Bin::Train.run(&train_args(&args));
    let err = common::stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("holds a run"), "{err}");
    assert_eq!(
        std::fs::read(out.join("checkpoint.safetensors")).unwrap(),
        before
    );
    let (ok, err) = train(&[&args[..], &["--force"]].concat());
    assert!(ok && err.contains("moved the old run"), "{err}");
    let moved: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("run.old-"))
        .collect();
    assert_eq!(moved.len(), 1);
    assert_eq!(
        std::fs::read(moved[0].path().join("checkpoint.safetensors")).unwrap(),
        before
    );
}
