#![cfg(feature = "native")]
//! Property tests of every file reader: random truncations and byte flips never panic, and
//! never load changed data without an error. (A flip may hit bytes that carry no data, such as
//! JSON whitespace or a zip timestamp: then what loads must equal the original exactly.)

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::tensor::Device;
use proptest::prelude::*;
use rpin::model::weights::{load_bytes, read_file, read_safetensors, TensorMap};
use rpin::model::{Rpin, RpinConfig};

use common::REPO;

fn config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

fn same(a: &TensorMap, b: &TensorMap) -> bool {
    a.len() == b.len()
        && a.iter().all(|(k, t)| {
            b.get(k).is_some_and(|u| {
                u.shape == t.shape
                    && u.data.len() == t.data.len()
                    && u.data
                        .iter()
                        .zip(&t.data)
                        .all(|(x, y)| x.to_bits() == y.to_bits())
            })
        })
}

/// `bytes` with each (position, xor) applied; positions wrap around the length.
fn damaged(bytes: &[u8], flips: &[(usize, u8)]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for &(at, x) in flips {
        let i = at % b.len();
        b[i] ^= x;
    }
    b
}

fn flips() -> impl Strategy<Value = Vec<(usize, u8)>> {
    prop::collection::vec((any::<usize>(), 1u8..=255), 1..8)
}

/// More flips, for the tensor data: each position is taken into the data part of the file.
fn data_flips() -> impl Strategy<Value = Vec<(usize, u8)>> {
    prop::collection::vec((any::<usize>(), 1u8..=255), 1..64)
}

fn weights_bytes() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let mut m = Rpin::new(&RpinConfig::simb_small(), 3, &Device::flex()).unwrap();
        rpin::model::weights::save_bytes(&mut m, BTreeMap::new()).unwrap()
    })
}

/// A real checkpoint (with Adam moments) from a one-step run of the `train` binary.
fn checkpoint_bytes() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let dir = common::Scratch::new("fuzz-run");
        let (ok, err) = common::train(&["--out", &dir.arg("run")]);
        assert!(ok, "{err}");
        std::fs::read(dir.join("run/checkpoint.safetensors")).unwrap()
    })
}

struct TempFile(PathBuf);

impl TempFile {
    fn new(tag: &str, bytes: &[u8]) -> Self {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static N: AtomicUsize = AtomicUsize::new(0);
        let p = std::env::temp_dir().join(format!(
            "rpin-fuzz-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::write(&p, bytes).unwrap();
        TempFile(p)
    }
    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// The two kinds of rpin file, each read as its user reads it.
#[derive(Clone, Copy, Debug)]
enum Kind {
    Weights,
    Checkpoint,
}

const KINDS: [Kind; 2] = [Kind::Weights, Kind::Checkpoint];

impl Kind {
    fn original(self) -> &'static [u8] {
        match self {
            Kind::Weights => weights_bytes(),
            Kind::Checkpoint => checkpoint_bytes(),
        }
    }

    /// The tensors that loading `bytes` gives: a model built from a weights file's own config
    /// (its tensors exported again), or a checkpoint loaded into a model and Adam (the file's
    /// tensors); `None` when it is refused.
    fn load(self, bytes: &[u8]) -> Option<TensorMap> {
        let d = Device::flex();
        match self {
            Kind::Weights => {
                let mut m = load_bytes(bytes, None, &d).ok()?;
                Some(rpin::model::weights::export(&mut m).into_iter().collect())
            }
            Kind::Checkpoint => {
                let f = TempFile::new("ckpt", bytes);
                let mut model = Rpin::new(&RpinConfig::simb_small(), 0, &d).unwrap();
                let mut adam = rpin::train::optim::Adam::new(0.0);
                rpin::train::checkpoint::load(f.path(), &mut model, &mut adam, &d).ok()?;
                Some(read_safetensors(bytes).unwrap().0)
            }
        }
    }

    /// Every cut is refused by the reader and by the loader.
    fn cut_is_refused(self, cut: usize) -> Result<(), TestCaseError> {
        let full = self.original();
        let b = &full[..cut % full.len()];
        prop_assert!(
            read_safetensors(b).is_err(),
            "{:?} cut at {} read",
            self,
            b.len()
        );
        prop_assert!(
            self.load(b).is_none(),
            "{:?} cut at {} loaded",
            self,
            b.len()
        );
        Ok(())
    }

    /// Flipped bytes anywhere: an error, or exactly the original.
    fn flips_change_nothing_that_loads(self, f: &[(usize, u8)]) -> Result<(), TestCaseError> {
        let b = damaged(self.original(), f);
        let (orig, orig_meta) = read_safetensors(self.original()).unwrap();
        if let Ok((t, meta)) = read_safetensors(&b) {
            prop_assert!(
                same(&t, &orig) && meta == orig_meta,
                "changed {:?} read",
                self
            );
        }
        if let Some(t) = self.load(&b) {
            prop_assert!(same(&t, &orig), "changed {:?} loaded", self);
        }
        Ok(())
    }

    /// Flips in the tensor data change it: the checksum refuses them.
    fn data_flips_are_refused(self, f: &[(usize, u8)]) -> Result<(), TestCaseError> {
        let full = self.original();
        let start = common::safetensors_header(full).1;
        let inside: Vec<(usize, u8)> = f
            .iter()
            .map(|&(at, x)| (start + at % (full.len() - start), x))
            .collect();
        let b = damaged(full, &inside);
        prop_assert!(
            read_safetensors(&b).is_err(),
            "{:?} with flipped data read",
            self
        );
        prop_assert!(
            self.load(&b).is_none(),
            "{:?} with flipped data loaded",
            self
        );
        Ok(())
    }
}

// Each case checks both kinds; a checkpoint load writes a file, so cases are few.
proptest! {
    #![proptest_config(config(32))]

    #[test]
    fn files_cut_short_are_refused(cut in 0usize..1 << 30) {
        for kind in KINDS {
            kind.cut_is_refused(cut)?;
        }
    }

    #[test]
    fn files_with_flipped_bytes_load_nothing_changed(f in flips()) {
        for kind in KINDS {
            kind.flips_change_nothing_that_loads(&f)?;
        }
    }

    #[test]
    fn files_with_flipped_data_are_refused(f in data_flips()) {
        for kind in KINDS {
            kind.data_flips_are_refused(&f)?;
        }
    }
}

fn pth() -> &'static (Vec<u8>, TensorMap) {
    static PTH: std::sync::OnceLock<(Vec<u8>, TensorMap)> = std::sync::OnceLock::new();
    PTH.get_or_init(|| {
        let p = Path::new(REPO).join("tests/fixtures/simb_seed0/checkpoint.pth");
        (std::fs::read(&p).unwrap(), read_file(&p).unwrap().0)
    })
}

proptest! {
    #![proptest_config(config(24))]

    /// An official checkpoint has no rpin checksum, but its zip entries carry CRC-32s.
    #[test]
    fn pth_cut_short_or_flipped_never_loads_changed_tensors(
        cut in prop::option::of(0usize..1 << 30),
        f in flips(),
    ) {
        let (bytes, orig) = pth();
        let b = match cut {
            Some(c) => bytes[..c % bytes.len()].to_vec(),
            None => damaged(bytes, &f),
        };
        let file = TempFile::new("pth", &b);
        match (cut, read_file(file.path())) {
            (Some(_), Ok(_)) => prop_assert!(false, "a cut .pth loaded"),
            (None, Ok((t, _))) => prop_assert!(same(&t, orig), "changed .pth tensors loaded"),
            (_, Err(_)) => {}
        }
    }
}

proptest! {
    #![proptest_config(config(64))]

    /// Labels and the task file have no checksum: damage must not panic, and a cut file is an
    /// error.
    #[test]
    fn labels_and_tasks_never_panic(cut in 0usize..1 << 30, f in flips()) {
        let labels = std::fs::read_to_string(Path::new(REPO).join("tests/fixtures/phyre_labels_200.json")).unwrap();
        let labels = labels.trim_end();
        let c = cut % labels.len();
        if labels.is_char_boundary(c) {
            prop_assert!(rpin::eval::agree::parse_labels(&labels[..c]).is_err());
        }
        let flipped = damaged(labels.as_bytes(), &f);
        let _ = rpin::eval::agree::parse_labels(&String::from_utf8_lossy(&flipped));
        let tasks = rpin::sim::phyre::tasks::TASKS_BIN;
        prop_assert!(rpin::sim::phyre::parse_tasks(&tasks[..cut % tasks.len()]).is_err());
        let _ = rpin::sim::phyre::parse_tasks(&damaged(tasks, &f));
    }
}
