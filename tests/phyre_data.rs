#![cfg(feature = "native")]
//! PHYRE training data (cached simulations) and the AUCCESS planning metric.

use rpin::data::phyre::{fill_batch, GenSettings, PhyreSet};
use rpin::plan::auccess;
use rpin::render::phyre::{MASK_SIZE, MODEL_SIZE};

fn settings() -> GenSettings {
    let mut g = GenSettings::new("ball_within_template", "train", 4);
    g.max_tasks = 3;
    g.attempts = 6;
    g.solved_per_task = 2;
    g
}

fn tmp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("rpin-phyre-{name}-{}.bin", std::process::id()))
}

#[test]
fn cache_is_reused_resumed_after_truncation_and_rebuilt_when_corrupt() {
    let g = settings();
    let path = tmp("cache");
    let _ = std::fs::remove_file(&path);
    let mut calls = 0;
    let first = PhyreSet::load_or_generate(&path, &g, |_, _| calls += 1).unwrap();
    assert!(calls > 0, "a missing cache is generated");
    assert!(!first.samples.is_empty());
    let whole = std::fs::read(&path).unwrap();

    // A complete cache is read back as is, without simulating.
    let mut calls = 0;
    let again = PhyreSet::load_or_generate(&path, &g, |_, _| calls += 1).unwrap();
    assert_eq!(calls, 0);
    assert_eq!(again.samples, first.samples);

    // Cut mid-record: the intact part is kept, the rest regenerated, the result identical.
    std::fs::write(&path, &whole[..whole.len() * 2 / 3]).unwrap();
    let resumed = PhyreSet::load_or_generate(&path, &g, |_, _| {}).unwrap();
    assert_eq!(resumed.samples, first.samples);
    assert_eq!(std::fs::read(&path).unwrap(), whole);

    // A flipped byte inside a record fails its checksum and is regenerated, never used.
    let mut bad = whole.clone();
    let at = bad.len() - 40;
    bad[at] ^= 0x5a;
    std::fs::write(&path, &bad).unwrap();
    let repaired = PhyreSet::load_or_generate(&path, &g, |_, _| {}).unwrap();
    assert_eq!(repaired.samples, first.samples);
    assert_eq!(std::fs::read(&path).unwrap(), whole);

    // Other settings: the file is rebuilt for them.
    let mut other = g.clone();
    other.frames = 3;
    let rebuilt = PhyreSet::load_or_generate(&path, &other, |_, _| {}).unwrap();
    assert!(rebuilt.samples.iter().all(|s| s.frames.len() == 3));
    let _ = std::fs::remove_file(&path);
}

#[test]
fn samples_are_balanced_per_task_and_batches_have_the_model_layout() {
    let g = settings();
    let path = tmp("batch");
    let _ = std::fs::remove_file(&path);
    let set = PhyreSet::load_or_generate(&path, &g, |_, _| {}).unwrap();
    let _ = std::fs::remove_file(&path);
    let mut tasks: Vec<usize> = set.samples.iter().map(|s| s.task).collect();
    tasks.dedup();
    assert_eq!(tasks.len(), 3, "every task contributes");
    for t in tasks {
        let of: Vec<_> = set.samples.iter().filter(|s| s.task == t).collect();
        let solved = of.iter().filter(|s| s.solved).count();
        let unsolved = of.len() - solved;
        assert!(
            solved <= 2 && unsolved == solved.max(1),
            "task {t}: {solved} / {unsolved}"
        );
    }
    let picked: Vec<_> = set.samples.iter().take(3).collect();
    let (t, o) = (3, 6);
    let b = fill_batch(&picked, t, o).unwrap();
    assert_eq!(b.images.len(), 3 * 3 * MODEL_SIZE * MODEL_SIZE);
    assert_eq!(b.boxes.len(), 3 * o * 4);
    assert_eq!(b.targets.len(), 3 * t * o * 4);
    assert_eq!(b.masks.len(), 3 * t * o * MASK_SIZE * MASK_SIZE);
    assert_eq!(b.labels.len(), 3);
    assert!(b.valid.contains(&1.0));
    // Targets are normalised centres inside the scene for valid objects.
    for (i, v) in b.valid.iter().enumerate() {
        if *v == 1.0 {
            let (bi, oi) = (i / o, i % o);
            let k = ((bi * t) * o + oi) * 4;
            assert!((0.0..=1.0).contains(&b.targets[k]) && (0.0..=1.0).contains(&b.targets[k + 1]));
        }
    }
    // Asking for more seconds than were recorded is an error, not a panic.
    assert!(fill_batch(&picked, 4, o).is_err());
}

#[test]
fn auccess_weights_early_successes() {
    assert!((auccess(Some(1), 100) - 1.0).abs() < 1e-12);
    assert_eq!(auccess(None, 100), 0.0);
    assert_eq!(auccess(Some(101), 100), 0.0);
    let second = 1.0 - 2f64.ln() / 101f64.ln();
    assert!((auccess(Some(2), 100) - second).abs() < 1e-12);
    assert!(auccess(Some(3), 100) < auccess(Some(2), 100));
}

/// A set with another sample count per task has its own cache file beside the default one,
/// searched among 25 candidates per sample.
#[test]
fn samples_per_task_get_their_own_cache_file() {
    let default = GenSettings::new("ball_within_template", "train", 11);
    assert_eq!(
        default.file_name(),
        "phyre-ball_within_template-train-0t-11s.bin"
    );
    let mut more = default.clone();
    more.set_samples_per_task(16);
    assert_eq!(
        more.file_name(),
        "phyre-ball_within_template-train-0t-11s-16pt.bin"
    );
    assert_eq!((more.solved_per_task, more.attempts), (16, 400));
    assert_eq!((default.solved_per_task, default.attempts), (4, 100));
}
