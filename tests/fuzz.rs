#![cfg(feature = "native")]
//! Property tests of every file reader: random truncations and byte flips never panic, and
//! never load changed data without an error. (A flip may hit bytes that carry no data, such as
//! JSON whitespace or a zip timestamp: then what loads must equal the original exactly.)

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::tensor::Device;
use proptest::prelude::*;
use rpin::model::weights::{load_bytes, read_file, read_safetensors, TensorMap};
use rpin::model::{Rpin, RpinConfig};

const REPO: &str = env!("CARGO_MANIFEST_DIR");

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

/// Flips that all land in the tensor data (after the header) of a safetensors file.
fn data_flips(bytes: &[u8]) -> impl Strategy<Value = Vec<(usize, u8)>> {
    let start = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let len = bytes.len() - start;
    prop::collection::vec((start..start + len, 1u8..=255), 1..64)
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
        let out = std::env::temp_dir().join(format!("rpin-fuzz-run-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_train"))
            .args([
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
                "--eval-every",
                "0",
                "--no-progress",
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let b = std::fs::read(out.join("checkpoint.safetensors")).unwrap();
        let _ = std::fs::remove_dir_all(&out);
        b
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

/// Reading rpin weights: the result is an error, or exactly the original.
fn check_weights(bytes: &[u8]) -> Result<(), TestCaseError> {
    let (orig, orig_meta) = read_safetensors(weights_bytes()).unwrap();
    if let Ok((t, meta)) = read_safetensors(bytes) {
        prop_assert!(
            same(&t, &orig) && meta == orig_meta,
            "changed weights loaded"
        );
    }
    if let Ok(mut m) = load_bytes(bytes, None, &Device::flex()) {
        let back: TensorMap = rpin::model::weights::export(&mut m).into_iter().collect();
        prop_assert!(same(&back, &orig), "changed weights built a model");
    }
    Ok(())
}

proptest! {
    #![proptest_config(config(48))]

    #[test]
    fn weights_cut_short_are_refused(cut in 0usize..1 << 30) {
        let full = weights_bytes();
        let cut = cut % full.len();
        prop_assert!(read_safetensors(&full[..cut]).is_err());
        prop_assert!(load_bytes(&full[..cut], None, &Device::flex()).is_err());
    }

    #[test]
    fn weights_with_flipped_bytes_are_refused(f in flips()) {
        check_weights(&damaged(weights_bytes(), &f))?;
    }

    #[test]
    fn weights_with_flipped_data_are_refused(f in data_flips(weights_bytes())) {
        let b = damaged(weights_bytes(), &f);
        prop_assert!(read_safetensors(&b).is_err());
        prop_assert!(load_bytes(&b, None, &Device::flex()).is_err());
    }
}

/// Loading a checkpoint into a model and Adam: an error, or exactly the original.
fn check_checkpoint(bytes: &[u8]) -> Result<(), TestCaseError> {
    let (orig, orig_meta) = read_safetensors(checkpoint_bytes()).unwrap();
    if let Ok((t, meta)) = read_safetensors(bytes) {
        prop_assert!(
            same(&t, &orig) && meta == orig_meta,
            "changed checkpoint read"
        );
    }
    let f = TempFile::new("ckpt", bytes);
    let d = Device::flex();
    let mut model = Rpin::new(&RpinConfig::simb_small(), 0, &d).unwrap();
    let mut adam = rpin::train::optim::Adam::new(0.0);
    if rpin::train::checkpoint::load(f.path(), &mut model, &mut adam, &d).is_ok() {
        prop_assert!(same(&read_safetensors(bytes).unwrap().0, &orig));
    }
    Ok(())
}

proptest! {
    #![proptest_config(config(24))]

    #[test]
    fn checkpoints_cut_short_are_refused(cut in 0usize..1 << 30) {
        let full = checkpoint_bytes();
        let f = TempFile::new("ckpt-cut", &full[..cut % full.len()]);
        let d = Device::flex();
        let mut model = Rpin::new(&RpinConfig::simb_small(), 0, &d).unwrap();
        let mut adam = rpin::train::optim::Adam::new(0.0);
        prop_assert!(rpin::train::checkpoint::load(f.path(), &mut model, &mut adam, &d).is_err());
    }

    #[test]
    fn checkpoints_with_flipped_bytes_are_refused(f in flips()) {
        check_checkpoint(&damaged(checkpoint_bytes(), &f))?;
    }

    #[test]
    fn checkpoints_with_flipped_data_are_refused(f in data_flips(checkpoint_bytes())) {
        let b = damaged(checkpoint_bytes(), &f);
        prop_assert!(read_safetensors(&b).is_err());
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
