#![cfg(feature = "native")]
//! Every bad-input probe of `rpin` and `train`, one table row each: the documented exit code,
//! one line on stderr that says what is wrong, and no file in the work folder created, changed
//! or removed.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::{train_args, Bin, Scratch, REPO};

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
    let (header, start) = common::safetensors_header(bytes);
    let o = &header[name]["data_offsets"];
    let (a, b) = (
        o[0].as_u64().unwrap() as usize,
        o[1].as_u64().unwrap() as usize,
    );
    start + a..start + b
}

/// Whole, checksummed weights with one value (1e6) that float16 cannot hold.
fn beyond_f16(weights: &[u8]) -> Vec<u8> {
    use rpin::model::weights::{read_safetensors, write_safetensors};
    let (tensors, meta) = read_safetensors(weights).unwrap();
    let mut named: Vec<_> = tensors.into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    named[0].1.data[0] = 1e6;
    write_safetensors(&named, meta).unwrap()
}

struct Fixture {
    dir: Scratch,
}

impl Fixture {
    /// Inputs for the probes in a fresh folder `name`; with `runs`, a finished training run
    /// and two copies of it (one with a corrupt checkpoint, one with a foreign one).
    fn new(name: &str, runs: bool) -> Self {
        let dir = Scratch::new(&format!("cli-{name}"));
        let p = |n: &str| dir.join(n);
        std::fs::write(p("keep.json"), "keep me\n").unwrap();
        std::fs::write(p("afile"), "a regular file\n").unwrap();
        let simb = std::fs::read(Path::new(REPO).join("weights/simb.safetensors")).unwrap();
        std::fs::write(p("simb.safetensors"), &simb).unwrap();
        let mut bad = simb.clone();
        let start = common::safetensors_header(&bad).1;
        let middle = start + (bad.len() - start) / 2;
        flip(&mut bad, middle, 64);
        std::fs::write(p("corrupt.safetensors"), &bad).unwrap();
        std::fs::write(p("truncated.safetensors"), &simb[..simb.len() / 2]).unwrap();
        std::fs::write(p("huge.safetensors"), beyond_f16(&simb)).unwrap();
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
        let (ok, err) = common::train(&["--out", &dir.arg("run")]);
        assert!(ok, "{err}");
        for copy in ["corrupt_run", "foreign_run"] {
            std::fs::create_dir(p(copy)).unwrap();
            for f in ["checkpoint.safetensors", "log.jsonl", "model.safetensors"] {
                std::fs::copy(p("run").join(f), p(copy).join(f)).unwrap();
            }
        }
        let ckpt_path = p("corrupt_run/checkpoint.safetensors");
        let mut ckpt = std::fs::read(&ckpt_path).unwrap();
        let header = common::safetensors_header(&ckpt).0;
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
        self.dir.arg(name)
    }
}

/// Every probe, one a line: the binary and its arguments, then `=>` and what its one line of
/// stderr must say. `{d}` is the fixture folder, `{repo}` the repository; `train` probes add
/// their flags to a tiny run ([`train_args`]). Each must exit 2 and change no file.
const PROBES: &str = r#"
rpin sim simb --videos 0 --out {d}/keep.json => --videos
rpin sim simb --videos 999999999999 --out {d}/keep.json => --videos
rpin sim simb --videos 1 --frames 0 --out {d}/keep.json => --frames
rpin sim simb --videos 1 --out {d}/norun => norun
rpin sim simb --videos 1 --out {d}/no/such/dir/x.json => x.json
rpin render simb --out /dev/full => /dev/full
rpin render simb --scale 100000 --out {d}/keep.json => --scale
rpin render phyre --task 00000:000 --out {d}/full.png => full.png
rpin render phyre --task 00000:000 --out /dev/full => /dev/full
rpin render phyre --task 00000:000 --action NaN,0.5,0.5 --out {d}/keep.json => finite
rpin eval --weights {d}/corrupt.safetensors --videos 2 => checksum
rpin eval --weights {d}/truncated.safetensors --videos 2 => truncated.safetensors
rpin eval --weights {d}/simb.safetensors --per-video 18446744073709551615 => --per-video
rpin eval --weights {d}/simb.safetensors --horizon 100000 => --horizon
rpin eval --weights {d}/simb.safetensors --horizon 60 --videos 2 => no SimB-3 test window
rpin eval --weights {d}/simb.safetensors --videos 0 => --videos
rpin eval --weights {d}/simb.safetensors --batch 0 => --batch
rpin eval --config phyre --setup ball_somewhere --weights {d}/phyre.safetensors => ball_somewhere
rpin eval --config simbxyz --weights {d}/simb.safetensors => simbxyz
rpin plan --config phyre --weights {d}/phyre.safetensors --candidates 18446744073709551615 => --candidates
rpin plan --config phyre --weights {d}/phyre.safetensors --candidates 99999999 => --candidates
rpin plan --config phyre --weights {d}/phyre.safetensors --candidates 5 --attempts 18446744073709551615 => --attempts
rpin plan --config phyrexyz --weights {d}/phyre.safetensors => phyrexyz
rpin plan --config simb --weights {d}/simb.safetensors --batch 0 => --batch
rpin plan --config simb --weights {d}/simb.safetensors --tasks 0 => --tasks
rpin plan --config simb --weights {d}/corrupt.safetensors => checksum
rpin eval --config simb-small --weights {d}/run/checkpoint.safetensors --videos 1 => rpin model export --checkpoint
rpin plan --config phyre --weights {d}/simb.safetensors --tasks 1 => not a PHYRE one
rpin plan --config phyre --weights {d}/phyre.safetensors --tasks 1 --results {d}/keep.json => keep.json
rpin plan --config phyre --weights {d}/phyre.safetensors --tasks 1 --resume => --results
rpin bench train --batch 1000000000 => --batch
rpin bench train --batch 0 => --batch
rpin bench train --config nope => nope
rpin bench model --reps 0 => --reps
rpin bench sim --secs NaN => --secs
rpin parity {repo}/tests/fixtures/simb_seed0 --tolerance NaN => --tolerance
rpin parity {repo}/tests/fixtures/simb_seed0 --tolerance 0 => --tolerance
rpin phyre-agree --labels {d}/empty_labels.json => no labelled actions
rpin phyre-agree --labels {d}/no_labels.json => no labelled actions
rpin phyre-agree --labels {d}/keep.json => keep.json
rpin phyre-agree --labels {repo}/tests/fixtures/phyre_labels_200.json --templates all => --templates
rpin model info --config nope => nope
rpin model export --checkpoint {d}/corrupt_run/checkpoint.safetensors --out {d}/keep.json => checksum
rpin model export --checkpoint {d}/truncated.safetensors --out {d}/keep.json => truncated.safetensors
rpin model export --f16 --checkpoint {d}/absent.safetensors --out {d}/keep.json => absent.safetensors
rpin model export --f16 --checkpoint {d}/corrupt.safetensors --out {d}/keep.json => checksum
rpin model export --f16 --checkpoint {d}/huge.safetensors --out {d}/keep.json => beyond float16's range
rpin model export --f16 --checkpoint {d}/simb.safetensors --out {d}/norun => norun
rpin model export --f16 --checkpoint {d}/simb.safetensors --out {d}/no/such/dir/x.safetensors => x.safetensors
train --lr=-1 --out {d}/new => --lr
train --lr NaN --out {d}/new => --lr
train --lr inf --out {d}/new => --lr
train --weight-decay NaN --out {d}/new => --weight-decay
train --weight-decay -1 --out {d}/new => --weight-decay
train --train-videos 0 --out {d}/new => must be positive
train --val-videos 0 --eval-every 1 --out {d}/new => must be positive
train --batch 100000000 --out {d}/new => --batch
train --steps 0 --out {d}/new => --steps
train --checkpoint-secs NaN --out {d}/new => --checkpoint-secs
train --checkpoint-secs -1 --out {d}/new => --checkpoint-secs
train --threads 0 --out {d}/new => --threads
train --pred-size-train 0 --out {d}/new => --pred-size-train
train --pred-size-train 100 --out {d}/new => do not fit
train --minutes 0 --out {d}/new => --minutes
train --samples-per-task 8 --out {d}/new => for PHYRE configs
train --config phyre-small --samples-per-task 0 --out {d}/new => --samples-per-task
train --discount-tau 2 --out {d}/new => --discount-tau
train --partner-drop 1.5 --out {d}/new => --partner-drop
train --config phyre-small --partner-drop 0.5 --out {d}/new => for SimB configs
train --setup ball_somewhere --out {d}/new => ball_somewhere
train --config nope --out {d}/new => nope
train --device gpu --out {d}/new => unknown device
train --out {d}/afile => not a folder
train --out {d}/run => holds a run
train --out {d}/run --resume --steps 2 => other settings
train --out {d}/corrupt_run --resume => checksum
train --out {d}/foreign_run --resume => not an rpin training checkpoint
train --out {d}/norun --resume => holds no checkpoint
train --out {d}/new --init {d}/truncated.safetensors => truncated.safetensors
train --out {d}/new --init {d}/corrupt.safetensors => checksum
train --out {d}/new --init {d}/keep.json => keep.json
"#;

#[test]
fn every_bad_input_is_one_line_exit_2_and_changes_no_file() {
    let fx = Fixture::new("probes", true);
    let dir = fx.dir.path().to_str().unwrap();
    let mut failures = Vec::new();
    for probe in PROBES.lines().filter(|l| !l.trim().is_empty()) {
        let (command, msg) = probe
            .split_once(" => ")
            .expect("a probe is COMMAND => MESSAGE");
        let command = command.replace("{d}", dir).replace("{repo}", REPO);
        let mut words = command.split_whitespace();
        let (bin, args): (Bin, Vec<String>) = match words.next() {
            Some("rpin") => (Bin::Rpin, words.map(String::from).collect()),
            Some("train") => (Bin::Train, train_args(&words.collect::<Vec<_>>())),
            other => panic!("unknown binary {other:?} in {probe}"),
        };
        let before = snapshot(fx.dir.path());
        let o = bin.run(&args);
        let err = common::stderr(&o);
        let after = snapshot(fx.dir.path());
        let what = format!("{bin:?} {}", args.join(" "));
        if o.status.code() != Some(2) {
            failures.push(format!(
                "{what}: exit {:?}, expected 2: {err}",
                o.status.code()
            ));
        } else if err.trim_end().lines().count() != 1 || !err.contains(msg) {
            failures.push(format!(
                "{what}: expected one line with '{msg}', got: {err}"
            ));
        } else if before != after {
            failures.push(format!("{what}: changed files in {dir}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Outputs replace a file whole or leave it alone; special files are written directly.
#[test]
fn outputs_are_written_whole_and_special_files_work() {
    let fx = Fixture::new("outputs", false);
    let out = fx.path("keep.json");
    let o = Bin::Rpin.run(&["sim", "simb", "--videos", "2", "--out", &out]);
    assert!(o.status.success(), "{}", common::stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(v["videos"].as_array().unwrap().len(), 2);
    // No temporary file is left beside it.
    let names: Vec<String> = std::fs::read_dir(fx.dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.contains(".tmp")), "{names:?}");
    for target in ["/dev/null".to_string(), fx.path("frame.png")] {
        let o = Bin::Rpin.run(&["render", "simb", "--out", &target]);
        assert!(o.status.success(), "{target}: {}", common::stderr(&o));
    }
    let png = image::open(fx.path("frame.png")).unwrap();
    assert!(png.width() > 0);
}

/// An official `.pth` checkpoint and the same weights as safetensors give the same tables.
#[test]
fn pth_and_safetensors_give_identical_outputs() {
    let fixture = format!("{REPO}/tests/fixtures/simb_seed0");
    let eval = |w: &str| {
        let weights = format!("{fixture}/{w}");
        let o = Bin::Rpin.run(&[
            "eval",
            "--weights",
            &weights,
            "--videos",
            "3",
            "--horizon",
            "10",
        ]);
        assert!(o.status.success(), "{w}: {}", common::stderr(&o));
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
    let o = Bin::Rpin.run(&[
        "model",
        "export",
        "--checkpoint",
        &old_path,
        "--out",
        &fx.path("new.safetensors"),
    ]);
    assert!(o.status.success(), "{}", common::stderr(&o));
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

/// `rpin model export --f16`, the page's half-size SimB weights: every tensor the float32 value
/// rounded to nearest even, the metadata kept, a checksum of the new bytes, and the model it
/// loads holds exactly those values.
#[test]
fn f16_export_rounds_every_tensor_and_loads_as_the_model() {
    use rpin::model::weights::{export, load_bytes, read_safetensors, CHECKSUM_KEY};
    let fx = Fixture::new("f16", false);
    let out = fx.path("simb.f16.safetensors");
    let src = fx.path("simb.safetensors");
    let o = Bin::Rpin.run(&[
        "model",
        "export",
        "--checkpoint",
        &src,
        "--out",
        &out,
        "--f16",
    ]);
    assert!(o.status.success(), "{}", common::stderr(&o));
    let (f32_bytes, f16_bytes) = (std::fs::read(&src).unwrap(), std::fs::read(&out).unwrap());
    let header = common::safetensors_header(&f16_bytes).0;
    let dtypes: Vec<&serde_json::Value> = header
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| *k != "__metadata__")
        .map(|(_, v)| &v["dtype"])
        .collect();
    assert!(
        dtypes.len() > 100 && dtypes.iter().all(|d| *d == "F16"),
        "{dtypes:?}"
    );
    assert!(
        f16_bytes.len() * 100 < f32_bytes.len() * 51,
        "{} bytes",
        f16_bytes.len()
    );
    let (orig, orig_meta) = read_safetensors(&f32_bytes).unwrap();
    let (_, meta) = read_safetensors(&f16_bytes).expect("the checksum matches");
    assert_ne!(meta[CHECKSUM_KEY], orig_meta[CHECKSUM_KEY]);
    let strip = |mut m: BTreeMap<String, String>| {
        m.remove(CHECKSUM_KEY);
        m
    };
    assert_eq!(strip(meta), strip(orig_meta));
    let mut model = load_bytes(
        &f16_bytes,
        Some(&rpin::model::RpinConfig::simb()),
        &burn::tensor::Device::flex(),
    )
    .expect("the float16 file loads as the SimB model");
    let loaded = export(&mut model);
    assert_eq!(loaded.len(), orig.len());
    let (mut values, mut rounded_up) = (0, 0);
    for (name, t) in &loaded {
        let want = &orig[name];
        assert_eq!(t.shape, want.shape, "{name}");
        for (i, (&got, &x)) in t.data.iter().zip(&want.data).enumerate() {
            let h = half::f16::from_bits(common::f16_bits(x)).to_f32();
            assert_eq!(
                got.to_bits(),
                h.to_bits(),
                "{name}[{i}]: {x} gave {got}, expected {h}"
            );
            values += 1;
            rounded_up += (h.abs() > x.abs()) as usize;
        }
    }
    // Rounding, not truncation: a good part of the values moved away from zero.
    eprintln!("{values} values, {rounded_up} rounded up in magnitude");
    assert!(rounded_up * 4 > values, "{rounded_up} of {values}");
}
