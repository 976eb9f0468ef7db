//! Helpers shared by the integration tests: optional fixtures, scratch folders, the binaries and
//! a tiny training run's flags. Each test file uses a part of them.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub const REPO: &str = env!("CARGO_MANIFEST_DIR");

/// `CI=true` is set: every fixture must be there.
pub fn ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v == "true")
}

/// `path` when it exists. A missing one fails the test under `CI=true` (CI must run every
/// check) and otherwise prints a line and gives `None`, so the caller skips what needs it.
pub fn fixture(path: impl AsRef<Path>) -> Option<PathBuf> {
    fixture_in(path.as_ref(), ci())
}

/// [`fixture`] with the CI setting passed in (so that both branches can be tested).
pub fn fixture_in(path: &Path, ci: bool) -> Option<PathBuf> {
    if path.exists() {
        return Some(path.to_path_buf());
    }
    assert!(
        !ci,
        "{} is missing: under CI=true every fixture must be present",
        path.display()
    );
    eprintln!(
        "NOTE: {} is not present; skipping what needs it",
        path.display()
    );
    None
}

/// A fresh, empty folder under the system's temporary folder, removed when dropped. The
/// process id keeps concurrent test runs apart.
pub struct Scratch(PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("rpin-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    pub fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    /// [`Scratch::join`] as a command-line argument.
    pub fn arg(&self, name: &str) -> String {
        self.join(name).to_str().unwrap().to_string()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[derive(Clone, Copy, Debug)]
pub enum Bin {
    Rpin,
    Train,
}

impl Bin {
    /// The binary as a command, run in the repository root.
    pub fn command(self) -> Command {
        let exe = match self {
            Bin::Rpin => env!("CARGO_BIN_EXE_rpin"),
            Bin::Train => env!("CARGO_BIN_EXE_train"),
        };
        let mut c = Command::new(exe);
        c.current_dir(REPO);
        c
    }

    pub fn run<S: AsRef<std::ffi::OsStr>>(self, args: &[S]) -> Output {
        self.command().args(args).output().unwrap()
    }
}

/// The stderr of a run, as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A tiny SimB run's flags (one step of batch 2 on two videos, no validation, one thread);
/// `extra` replaces or adds flags (a flag not followed by a value is a switch).
pub fn train_args(extra: &[&str]) -> Vec<String> {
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

/// `train` with [`train_args`]`(extra)`: whether it succeeded, and its stderr.
pub fn train(extra: &[&str]) -> (bool, String) {
    let o = Bin::Train.run(&train_args(extra));
    (o.status.success(), stderr(&o))
}

/// The JSON header of a safetensors file and where its data starts.
pub fn safetensors_header(bytes: &[u8]) -> (serde_json::Value, usize) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    (serde_json::from_slice(&bytes[8..8 + n]).unwrap(), 8 + n)
}

/// float32 to float16 bits, rounded to nearest with ties to even, written out from IEEE 754 as
/// the page's earlier JavaScript converter did: a check of `rpin model export --f16` that does not
/// go through the `half` crate the export uses.
pub fn f16_bits(x: f32) -> u16 {
    let b = x.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let e8 = ((b >> 23) & 0xff) as i32;
    let mut m = b & 0x7f_ffff;
    if e8 == 0xff {
        return sign | 0x7c00 | if m != 0 { 0x200 } else { 0 };
    }
    let e = e8 - 127 + 15;
    if e >= 31 {
        return sign | 0x7c00;
    }
    let (shift, mut h) = if e <= 0 {
        // A float16 subnormal, or zero below half the smallest one.
        if e < -10 {
            return sign;
        }
        m |= 0x80_0000;
        let shift = (14 - e) as u32;
        (shift, m >> shift)
    } else {
        (13, ((e as u32) << 10) | (m >> 13))
    };
    let rest = m & ((1 << shift) - 1);
    let half = 1 << (shift - 1);
    if rest > half || (rest == half && h & 1 == 1) {
        h += 1; // a carry into the exponent is right, up to infinity
    }
    sign | h as u16
}
