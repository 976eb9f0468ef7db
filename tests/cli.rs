#![cfg(feature = "native")]
//! Every bad-input probe of `rpin` and `train`, one table row each: the documented exit code,
//! one line on stderr that says what is wrong, and no file in the work folder created, changed
//! or removed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

const REPO: &str = env!("CARGO_MANIFEST_DIR");

#[derive(Clone, Copy, Debug)]
enum Bin {
    Rpin,
    Train,
}

/// Every path under `dir` with a hash of its contents (a symlink: its target).
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, String> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let m = std::fs::symlink_metadata(&p).unwrap();
            let v = if m.file_type().is_symlink() {
                format!("-> {}", std::fs::read_link(&p).unwrap().display())
            } else if m.is_dir() {
                stack.push(p.clone());
                "dir".into()
            } else {
                format!("{:016x}", rpin::hash::fnv1a64(&std::fs::read(&p).unwrap()))
            };
            out.insert(p, v);
        }
    }
    out
}

fn flip(bytes: &mut [u8], at: usize, n: usize) {
    for b in &mut bytes[at..at + n] {
        *b ^= 0x5a;
    }
}

/// Where the data of tensor `name` lies in a safetensors file.
fn tensor_range(bytes: &[u8], name: &str) -> std::ops::Range<usize> {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let o = &header[name]["data_offsets"];
    let (a, b) = (
        o[0].as_u64().unwrap() as usize,
        o[1].as_u64().unwrap() as usize,
    );
    8 + n + a..8 + n + b
}

fn data_start(bytes: &[u8]) -> usize {
    8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize
}

fn run(bin: Bin, args: &[String]) -> std::process::Output {
    let exe = match bin {
        Bin::Rpin => env!("CARGO_BIN_EXE_rpin"),
        Bin::Train => env!("CARGO_BIN_EXE_train"),
    };
    Command::new(exe)
        .args(args)
        .current_dir(REPO)
        .output()
        .unwrap()
}

/// A tiny SimB run's flags; `extra` replaces or adds flags (a flag given alone is a switch).
fn train_args(extra: &[&str]) -> Vec<String> {
    let mut base: Vec<(String, Option<String>)> = [
        ("--config", "simb-small"),
        ("--steps", "1"),
        ("--batch", "2"),
        ("--train-videos", "2"),
        ("--val-videos", "1"),
        ("--eval-every", "0"),
        ("--threads", "1"),
    ]
    .iter()
    .map(|(k, v)| (k.to_string(), Some(v.to_string())))
    .collect();
    base.push(("--no-progress".into(), None));
    let mut i = 0;
    while i < extra.len() {
        let k = extra[i].to_string();
        let v = extra
            .get(i + 1)
            .filter(|v| !v.starts_with("--"))
            .map(|v| v.to_string());
        i += 1 + v.is_some() as usize;
        if let Some(slot) = base.iter_mut().find(|(key, _)| *key == k) {
            slot.1 = v;
        } else {
            base.push((k, v));
        }
    }
    base.into_iter()
        .flat_map(|(k, v)| std::iter::once(k).chain(v))
        .collect()
}

struct Fixture {
    dir: PathBuf,
}

impl Fixture {
    /// Inputs for the probes in a fresh folder `name`; with `runs`, a finished training run
    /// and two copies of it (one with a corrupt checkpoint, one with a foreign one).
    fn new(name: &str, runs: bool) -> Self {
        let dir = std::env::temp_dir().join(format!("rpin-cli-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let p = |n: &str| dir.join(n);
        std::fs::write(p("keep.json"), "keep me\n").unwrap();
        std::fs::write(p("afile"), "a regular file\n").unwrap();
        let simb = std::fs::read(Path::new(REPO).join("weights/simb.safetensors")).unwrap();
        std::fs::write(p("simb.safetensors"), &simb).unwrap();
        let mut bad = simb.clone();
        let at = data_start(&bad) + (bad.len() - data_start(&bad)) / 2;
        flip(&mut bad, at, 64);
        std::fs::write(p("corrupt.safetensors"), &bad).unwrap();
        std::fs::write(p("truncated.safetensors"), &simb[..simb.len() / 2]).unwrap();
        std::fs::copy(
            Path::new(REPO).join("weights/phyre.safetensors"),
            p("phyre.safetensors"),
        )
        .unwrap();
        std::fs::write(p("empty_labels.json"), r#"{"tasks":{}}"#).unwrap();
        std::fs::write(p("no_labels.json"), r#"{"tasks":{"00000:000":[]}}"#).unwrap();
        std::os::unix::fs::symlink("/dev/full", p("full.png")).unwrap();
        std::fs::create_dir(p("norun")).unwrap();
        if !runs {
            return Fixture { dir };
        }
        let o = run(
            Bin::Train,
            &train_args(&["--out", p("run").to_str().unwrap()]),
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        for copy in ["corrupt_run", "foreign_run"] {
            std::fs::create_dir(p(copy)).unwrap();
            for f in ["checkpoint.safetensors", "log.jsonl", "model.safetensors"] {
                std::fs::copy(p("run").join(f), p(copy).join(f)).unwrap();
            }
        }
        let ckpt_path = p("corrupt_run/checkpoint.safetensors");
        let mut ckpt = std::fs::read(&ckpt_path).unwrap();
        let header: serde_json::Value = {
            let n = u64::from_le_bytes(ckpt[..8].try_into().unwrap()) as usize;
            serde_json::from_slice(&ckpt[8..8 + n]).unwrap()
        };
        let moment = header
            .as_object()
            .unwrap()
            .keys()
            .filter(|k| k.starts_with("adam_"))
            .find(|k| tensor_range(&ckpt, k).len() >= 1024 + 16)
            .expect("an Adam moment of at least 260 values")
            .clone();
        let r = tensor_range(&ckpt, &moment);
        flip(&mut ckpt, r.start + 16, 256);
        std::fs::write(&ckpt_path, &ckpt).unwrap();
        std::fs::write(p("foreign_run/checkpoint.safetensors"), &simb).unwrap();
        Fixture { dir }
    }

    fn path(&self, name: &str) -> String {
        self.dir.join(name).to_str().unwrap().to_string()
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[test]
fn every_bad_input_is_one_line_exit_2_and_changes_no_file() {
    let fx = Fixture::new("probes", true);
    let d = |n: &str| fx.path(n);
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let simb = d("simb.safetensors");
    let phyre = d("phyre.safetensors");
    let labels = format!("{REPO}/tests/fixtures/phyre_labels_200.json");
    let parity = format!("{REPO}/tests/fixtures/simb_seed0");
    use Bin::{Rpin, Train};
    #[rustfmt::skip]
    let probes: Vec<(Bin, Vec<String>, i32, String)> = vec![
        (Rpin, s(&["sim", "simb", "--videos", "0", "--out", &d("keep.json")]), 2, "--videos".into()),
        (Rpin, s(&["sim", "simb", "--videos", "999999999999", "--out", &d("keep.json")]), 2, "--videos".into()),
        (Rpin, s(&["sim", "simb", "--videos", "1", "--frames", "0", "--out", &d("keep.json")]), 2, "--frames".into()),
        (Rpin, s(&["sim", "simb", "--videos", "1", "--out", &d("norun")]), 2, "norun".into()),
        (Rpin, s(&["sim", "simb", "--videos", "1", "--out", &d("no/such/dir/x.json")]), 2, "x.json".into()),
        (Rpin, s(&["render", "simb", "--out", "/dev/full"]), 2, "/dev/full".into()),
        (Rpin, s(&["render", "simb", "--scale", "100000", "--out", &d("keep.json")]), 2, "--scale".into()),
        (Rpin, s(&["render", "phyre", "--task", "00000:000", "--out", &d("full.png")]), 2, "full.png".into()),
        (Rpin, s(&["render", "phyre", "--task", "00000:000", "--out", "/dev/full"]), 2, "/dev/full".into()),
        (Rpin, s(&["render", "phyre", "--task", "00000:000", "--action", "NaN,0.5,0.5", "--out", &d("keep.json")]), 2, "finite".into()),
        (Rpin, s(&["eval", "--weights", &d("corrupt.safetensors"), "--videos", "2"]), 2, "checksum".into()),
        (Rpin, s(&["eval", "--weights", &d("truncated.safetensors"), "--videos", "2"]), 2, "truncated.safetensors".into()),
        (Rpin, s(&["eval", "--weights", &simb, "--per-video", "18446744073709551615"]), 2, "--per-video".into()),
        (Rpin, s(&["eval", "--weights", &simb, "--horizon", "100000"]), 2, "--horizon".into()),
        (Rpin, s(&["eval", "--weights", &simb, "--horizon", "60", "--videos", "2"]), 2, "no SimB-3 test window".into()),
        (Rpin, s(&["eval", "--weights", &simb, "--videos", "0"]), 2, "--videos".into()),
        (Rpin, s(&["eval", "--weights", &simb, "--batch", "0"]), 2, "--batch".into()),
        (Rpin, s(&["eval", "--config", "phyre", "--setup", "ball_somewhere", "--weights", &phyre]), 2, "ball_somewhere".into()),
        (Rpin, s(&["eval", "--config", "simbxyz", "--weights", &simb]), 2, "simbxyz".into()),
        (Rpin, s(&["plan", "--config", "phyre", "--weights", &phyre, "--candidates", "18446744073709551615"]), 2, "--candidates".into()),
        (Rpin, s(&["plan", "--config", "phyre", "--weights", &phyre, "--candidates", "99999999"]), 2, "--candidates".into()),
        (Rpin, s(&["plan", "--config", "phyre", "--weights", &phyre, "--candidates", "5", "--attempts", "18446744073709551615"]), 2, "--attempts".into()),
        (Rpin, s(&["plan", "--config", "phyrexyz", "--weights", &phyre]), 2, "phyrexyz".into()),
        (Rpin, s(&["plan", "--config", "simb", "--weights", &simb, "--batch", "0"]), 2, "--batch".into()),
        (Rpin, s(&["plan", "--config", "simb", "--weights", &simb, "--tasks", "0"]), 2, "--tasks".into()),
        (Rpin, s(&["plan", "--config", "simb", "--weights", &d("corrupt.safetensors")]), 2, "checksum".into()),
        (Rpin, s(&["plan", "--config", "phyre", "--weights", &simb, "--tasks", "1"]), 2, "not a PHYRE one".into()),
        (Rpin, s(&["plan", "--config", "phyre", "--weights", &phyre, "--tasks", "1", "--results", &d("keep.json")]), 2, "keep.json".into()),
        (Rpin, s(&["plan", "--config", "phyre", "--weights", &phyre, "--tasks", "1", "--resume"]), 2, "--results".into()),
        (Rpin, s(&["bench", "train", "--batch", "1000000000"]), 2, "--batch".into()),
        (Rpin, s(&["bench", "train", "--batch", "0"]), 2, "--batch".into()),
        (Rpin, s(&["bench", "train", "--config", "nope"]), 2, "nope".into()),
        (Rpin, s(&["bench", "model", "--reps", "0"]), 2, "--reps".into()),
        (Rpin, s(&["bench", "sim", "--secs", "NaN"]), 2, "--secs".into()),
        (Rpin, s(&["parity", &parity, "--tolerance", "NaN"]), 2, "--tolerance".into()),
        (Rpin, s(&["parity", &parity, "--tolerance", "0"]), 2, "--tolerance".into()),
        (Rpin, s(&["phyre-agree", "--labels", &d("empty_labels.json")]), 2, "no labelled actions".into()),
        (Rpin, s(&["phyre-agree", "--labels", &d("no_labels.json")]), 2, "no labelled actions".into()),
        (Rpin, s(&["phyre-agree", "--labels", &d("keep.json")]), 2, "keep.json".into()),
        (Rpin, s(&["phyre-agree", "--labels", &labels, "--templates", "all"]), 2, "--templates".into()),
        (Rpin, s(&["model", "info", "--config", "nope"]), 2, "nope".into()),
        (Rpin, s(&["model", "export", "--checkpoint", &d("corrupt_run/checkpoint.safetensors"), "--out", &d("keep.json")]), 2, "checksum".into()),
        (Rpin, s(&["model", "export", "--checkpoint", &d("truncated.safetensors"), "--out", &d("keep.json")]), 2, "truncated.safetensors".into()),
        (Train, train_args(&["--lr=-1", "--out", &d("new")]), 2, "--lr".into()),
        (Train, train_args(&["--lr", "NaN", "--out", &d("new")]), 2, "--lr".into()),
        (Train, train_args(&["--lr", "inf", "--out", &d("new")]), 2, "--lr".into()),
        (Train, train_args(&["--weight-decay", "NaN", "--out", &d("new")]), 2, "--weight-decay".into()),
        (Train, train_args(&["--weight-decay", "-1", "--out", &d("new")]), 2, "--weight-decay".into()),
        (Train, train_args(&["--train-videos", "0", "--out", &d("new")]), 2, "must be positive".into()),
        (Train, train_args(&["--val-videos", "0", "--eval-every", "1", "--out", &d("new")]), 2, "must be positive".into()),
        (Train, train_args(&["--batch", "100000000", "--out", &d("new")]), 2, "--batch".into()),
        (Train, train_args(&["--steps", "0", "--out", &d("new")]), 2, "--steps".into()),
        (Train, train_args(&["--checkpoint-secs", "NaN", "--out", &d("new")]), 2, "--checkpoint-secs".into()),
        (Train, train_args(&["--checkpoint-secs", "-1", "--out", &d("new")]), 2, "--checkpoint-secs".into()),
        (Train, train_args(&["--threads", "0", "--out", &d("new")]), 2, "--threads".into()),
        (Train, train_args(&["--pred-size-train", "0", "--out", &d("new")]), 2, "--pred-size-train".into()),
        (Train, train_args(&["--pred-size-train", "100", "--out", &d("new")]), 2, "do not fit".into()),
        (Train, train_args(&["--minutes", "0", "--out", &d("new")]), 2, "--minutes".into()),
        (Train, train_args(&["--discount-tau", "2", "--out", &d("new")]), 2, "--discount-tau".into()),
        (Train, train_args(&["--setup", "ball_somewhere", "--out", &d("new")]), 2, "ball_somewhere".into()),
        (Train, train_args(&["--config", "nope", "--out", &d("new")]), 2, "nope".into()),
        (Train, train_args(&["--device", "gpu", "--out", &d("new")]), 2, "unknown device".into()),
        (Train, train_args(&["--out", &d("afile")]), 2, "not a folder".into()),
        (Train, train_args(&["--out", &d("run")]), 2, "holds a run".into()),
        (Train, train_args(&["--out", &d("run"), "--resume", "--steps", "2"]), 2, "other settings".into()),
        (Train, train_args(&["--out", &d("corrupt_run"), "--resume"]), 2, "checksum".into()),
        (Train, train_args(&["--out", &d("foreign_run"), "--resume"]), 2, "not an rpin training checkpoint".into()),
        (Train, train_args(&["--out", &d("norun"), "--resume"]), 2, "holds no checkpoint".into()),
        (Train, train_args(&["--out", &d("new"), "--init", &d("truncated.safetensors")]), 2, "truncated.safetensors".into()),
        (Train, train_args(&["--out", &d("new"), "--init", &d("corrupt.safetensors")]), 2, "checksum".into()),
        (Train, train_args(&["--out", &d("new"), "--init", &d("keep.json")]), 2, "keep.json".into()),
    ];
    let mut failures = Vec::new();
    for (bin, args, code, msg) in &probes {
        let before = snapshot(&fx.dir);
        let o = run(*bin, args);
        let err = String::from_utf8_lossy(&o.stderr);
        let after = snapshot(&fx.dir);
        let what = format!("{bin:?} {}", args.join(" "));
        if o.status.code() != Some(*code) {
            failures.push(format!(
                "{what}: exit {:?}, expected {code}: {err}",
                o.status.code()
            ));
        } else if err.trim_end().lines().count() != 1 || !err.contains(msg.as_str()) {
            failures.push(format!(
                "{what}: expected one line with '{msg}', got: {err}"
            ));
        } else if before != after {
            failures.push(format!("{what}: changed files in {}", fx.dir.display()));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Outputs replace a file whole or leave it alone; special files are written directly.
#[test]
fn outputs_are_written_whole_and_special_files_work() {
    let fx = Fixture::new("outputs", false);
    let out = fx.path("keep.json");
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let o = run(
        Bin::Rpin,
        &s(&["sim", "simb", "--videos", "2", "--out", &out]),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(v["videos"].as_array().unwrap().len(), 2);
    // No temporary file is left beside it.
    let names: Vec<String> = std::fs::read_dir(&fx.dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.contains(".tmp")), "{names:?}");
    for target in ["/dev/null".to_string(), fx.path("frame.png")] {
        let o = run(Bin::Rpin, &s(&["render", "simb", "--out", &target]));
        assert!(
            o.status.success(),
            "{target}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let png = image::open(fx.path("frame.png")).unwrap();
    assert!(png.width() > 0);
}

/// An official `.pth` checkpoint and the same weights as safetensors give the same tables.
#[test]
fn pth_and_safetensors_give_identical_outputs() {
    let fixture = format!("{REPO}/tests/fixtures/simb_seed0");
    let eval = |w: &str| {
        let o = run(
            Bin::Rpin,
            &[
                "eval",
                "--weights",
                &format!("{fixture}/{w}"),
                "--videos",
                "3",
                "--horizon",
                "10",
            ]
            .map(String::from),
        );
        assert!(
            o.status.success(),
            "{w}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8(o.stdout).unwrap()
    };
    let (a, b) = (eval("checkpoint.pth"), eval("weights.safetensors"));
    assert!(a.contains("| rpin"), "{a}");
    assert_eq!(a, b);
}

/// A weights file from before checksums is refused, and `rpin model export` rewrites it with
/// the checksum and the same tensors.
#[test]
fn weights_without_their_checksum_are_refused_and_can_be_rewritten() {
    use rpin::model::weights::{read_safetensors, CHECKSUM_KEY};
    let fx = Fixture::new("rewrite", false);
    let bytes = std::fs::read(fx.path("simb.safetensors")).unwrap();
    let (tensors, mut meta) = read_safetensors(&bytes).unwrap();
    assert!(
        meta.contains_key(CHECKSUM_KEY),
        "shipped weights carry a checksum"
    );
    meta.remove(CHECKSUM_KEY);
    let raw: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
        .iter()
        .map(|(n, t)| {
            (
                n.clone(),
                t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                t.shape.clone(),
            )
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView)> = raw
        .iter()
        .map(|(n, b, s)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)
                    .unwrap(),
            )
        })
        .collect();
    let old =
        safetensors::tensor::serialize(views, Some(meta.clone().into_iter().collect())).unwrap();
    let old_path = fx.path("old.safetensors");
    std::fs::write(&old_path, &old).unwrap();
    assert!(read_safetensors(&old).is_err());
    let o = run(
        Bin::Rpin,
        &[
            "model",
            "export",
            "--checkpoint",
            &old_path,
            "--out",
            &fx.path("new.safetensors"),
        ]
        .map(String::from),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (back, back_meta) =
        read_safetensors(&std::fs::read(fx.path("new.safetensors")).unwrap()).unwrap();
    assert_eq!(back.len(), tensors.len());
    for (n, t) in &tensors {
        assert_eq!(back[n].shape, t.shape, "{n}");
        assert!(
            back[n]
                .data
                .iter()
                .zip(&t.data)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "{n} changed"
        );
    }
    let mut without = back_meta.clone();
    without.remove(CHECKSUM_KEY);
    assert_eq!(without, meta);
}
