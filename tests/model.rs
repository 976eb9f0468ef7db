#![cfg(feature = "native")]
//! The model against the official code: parity fixtures, parameter counts, and every kind of bad
//! weights file.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::tensor::Device;
use rpin::model::weights::{
    load_bytes, load_into, param_count, read_file, read_safetensors, save_bytes, write_safetensors,
    WeightsError,
};
use rpin::model::{Rpin, RpinConfig};

fn fixture() -> PathBuf {
    Path::new(common::REPO).join("tests/fixtures/simb_seed0")
}

/// A fixture folder of the shared parity set (outside the repository: the PHYRE ones are too
/// large to commit); missing, it fails under `CI=true` and is skipped otherwise.
fn shared(name: &str) -> Option<PathBuf> {
    common::fixture(Path::new(common::REPO).join("../shared/parity").join(name))
}

/// Runs a gradient or step check on a shared folder and prints its report; `None` where the
/// folder is missing outside CI.
fn shared_check(
    name: &str,
    check: fn(&Path, &Device) -> Result<rpin::parity::Report, String>,
) -> Option<rpin::parity::Report> {
    let d = shared(name)?;
    let r = check(&d, &Device::flex()).expect("parity run");
    for l in &r.lines {
        eprintln!("{l}");
    }
    Some(r)
}

#[test]
fn a_missing_fixture_fails_under_ci_and_is_skipped_otherwise() {
    let absent = Path::new(common::REPO).join("tests/fixtures/no-such-fixture");
    assert_eq!(common::fixture_in(&absent, false), None);
    let ci = std::panic::catch_unwind(|| common::fixture_in(&absent, true));
    assert!(ci.is_err(), "CI=true must fail on a missing fixture");
    assert_eq!(common::fixture_in(&fixture(), true), Some(fixture()));
}

fn parity(dir: &Path) {
    let r = rpin::parity::run(dir, &Device::flex()).expect("parity run");
    for l in &r.lines {
        eprintln!("{l}");
    }
    eprintln!("max_abs_diff {:.3e}", r.max_diff);
    assert!(!r.failed, "parity failed for {}", dir.display());
    assert!(r.max_diff <= 1e-4);
    // Both weight files of the SimB fixture are exercised.
    if dir.join("checkpoint.pth").exists() {
        assert!(r.lines.iter().any(|l| l.contains("checkpoint.pth")));
    }
}

#[test]
fn simb_parity_fixture_matches_official_outputs() {
    parity(&fixture());
}

/// One official training step's gradients on the CPU backend (SimB). The PHYRE folders' gradients
/// are within the fixture's tolerance on burn-flex only with one ReLU unit at its kink on
/// PyTorch's side (see the next test).
#[test]
fn official_simb_gradients_match() {
    let Some(r) = shared_check("simb_seed0", rpin::parity::run_grads) else {
        return;
    };
    assert!(!r.failed, "SimB gradients out of tolerance");
    assert!(r
        .lines
        .iter()
        .any(|l| l.starts_with("gradients: 224 tensors")));
}

/// Three official training steps (Adam, the warmup schedule, BatchNorm's running statistics) on
/// the CPU backend. The trajectory passes a rollout ReLU unit through its kink at the second
/// step: PyTorch's own float64 gradient at rpin's weights after one step differs from the one at
/// PyTorch's weights there by 4.5e-4 in that unit's channel, and Adam turns that into a whole
/// learning rate on its weights. With the unit on PyTorch's side everything is within the
/// README's tolerances (worst ratio 0.26 here); a wrong optimizer would not be mended by it.
#[test]
fn official_simb_training_steps_match() {
    let Some(r) = shared_check("simb_seed0", rpin::parity::run_steps) else {
        return;
    };
    assert!(!r.failed, "SimB training steps out of tolerance");
    // Other matrix kernels round differently and may meet another unit at its kink.
    assert!(r.flipped.len() <= 2, "{} units flipped", r.flipped.len());
}

/// On burn-flex the PHYRE gradients are outside the fixture's tolerance because one ReLU unit of
/// the rollout lies 1e-6 from its kink, on the other side from PyTorch's: the check must find
/// that unit and, with it on PyTorch's side, come within the tolerance (the worst ratio falls
/// from 17 to 0.98 here). A wrong backward pass would not be mended by one unit.
#[test]
fn phyre_gradients_differ_from_official_only_by_a_unit_at_its_kink() {
    let Some(r) = shared_check("phyre_seed0", rpin::parity::run_grads) else {
        return;
    };
    assert!(
        r.flipped.len() <= 1,
        "one unit at its kink explains the difference, not {}",
        r.flipped.len()
    );
    // Within the tolerance on this project's machine (AVX-512 matrix kernels); other kernels
    // round the analytically zero conv-bias gradients differently, by a few percent of it.
    assert!(
        !r.failed || r.ratio < 1.1,
        "worst ratio {} with the unit flipped",
        r.ratio
    );
}

#[test]
fn phyre_parity_fixtures_match_when_present() {
    for name in ["phyre_seed0", "phyre_plan_seed0"] {
        if let Some(d) = shared(name) {
            parity(&d);
        }
    }
}

#[test]
fn parameter_counts_equal_the_official_ones() {
    let d = Device::flex();
    for (name, want) in [
        ("simb", 1_208_996),
        ("phyre", 10_158_653),
        ("phyre-plan", 16_976_702),
    ] {
        let mut m = Rpin::new(&RpinConfig::preset(name).unwrap(), 0, &d).unwrap();
        let (p, _) = param_count(&mut m);
        eprintln!("{name}: {p} parameters");
        assert_eq!(p, want, "{name}");
    }
}

fn simb_tensors() -> rpin::model::weights::TensorMap {
    read_file(&fixture().join("weights.safetensors")).unwrap().0
}

fn mismatch(e: WeightsError) -> Vec<String> {
    match e {
        WeightsError::Mismatch(v) => v,
        other => panic!("expected a mismatch, got {other}"),
    }
}

#[test]
fn renamed_tensor_is_named_as_missing_and_unexpected() {
    let mut t = simb_tensors();
    let v = t.remove("bbox_decoder.weight").unwrap();
    t.insert("bbox_decoder.weights".into(), v);
    let mut m = Rpin::new(&RpinConfig::simb(), 0, &Device::flex()).unwrap();
    let p = mismatch(load_into(&mut m, t).unwrap_err());
    assert!(
        p.iter()
            .any(|s| s.contains("missing tensor bbox_decoder.weight ") && s.contains("[4, 576]")),
        "{p:?}"
    );
    assert!(
        p.iter()
            .any(|s| s.contains("unexpected tensor bbox_decoder.weights")),
        "{p:?}"
    );
}

#[test]
fn wrong_shape_names_expected_and_found() {
    let mut t = simb_tensors();
    let w = t.get_mut("predictor.0.weight").unwrap();
    w.shape = vec![64, 128, 1, 1];
    w.data.truncate(64 * 128);
    let mut m = Rpin::new(&RpinConfig::simb(), 0, &Device::flex()).unwrap();
    let p = mismatch(load_into(&mut m, t).unwrap_err());
    assert_eq!(p.len(), 1, "{p:?}");
    assert!(
        p[0].contains("predictor.0.weight has shape [64, 128, 1, 1], expected [64, 256, 1, 1]"),
        "{p:?}"
    );
}

#[test]
fn wrong_architecture_is_rejected_with_every_problem() {
    // SimB weights into the PHYRE architecture.
    let mut m = Rpin::new(&RpinConfig::phyre(), 0, &Device::flex()).unwrap();
    let p = mismatch(load_into(&mut m, simb_tensors()).unwrap_err());
    assert!(p.len() > 100, "{} problems", p.len());
    assert!(p
        .iter()
        .any(|s| s.contains("missing tensor mask_decoder.0.weight")));
    assert!(p.iter().any(
        |s| s.contains("backbone.conv1.weight has shape [16, 3, 7, 7], expected [64, 3, 7, 7]")
    ));
    assert!(p.iter().any(|s| s.contains("unexpected tensor graph.3.")));
}

#[test]
fn truncated_and_foreign_files_are_unreadable_not_panics() {
    let bytes = std::fs::read(fixture().join("weights.safetensors")).unwrap();
    for cut in [0, 7, 100, bytes.len() / 2, bytes.len() - 1] {
        let e = read_safetensors(&bytes[..cut]).unwrap_err();
        assert!(matches!(e, WeightsError::Unreadable(_)), "cut {cut}: {e}");
    }
    let e = load_bytes(b"this is not a weights file", None, &Device::flex()).unwrap_err();
    assert!(e.to_string().contains("unreadable"), "{e}");
    // A truncated .pth.
    let pth = std::fs::read(fixture().join("checkpoint.pth")).unwrap();
    let dir = std::env::temp_dir().join(format!("rpin-trunc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("cut.pth");
    std::fs::write(&p, &pth[..pth.len() / 3]).unwrap();
    let e = read_file(&p).unwrap_err();
    assert!(matches!(e, WeightsError::Unreadable(_)), "{e}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn half_precision_files_read_as_float32() {
    use safetensors::tensor::{serialize, Dtype, TensorView};
    let tensors = simb_tensors();
    let (name, t) = tensors.iter().find(|(_, t)| t.data.len() > 100).unwrap();
    let f16: Vec<u8> = t
        .data
        .iter()
        .flat_map(|&x| half::f16::from_f32(x).to_le_bytes())
        .collect();
    let bf16: Vec<u8> = t
        .data
        .iter()
        .flat_map(|&x| half::bf16::from_f32(x).to_le_bytes())
        .collect();
    for (dtype, raw, tolerance) in [(Dtype::F16, &f16, 1e-3), (Dtype::BF16, &bf16, 8e-3)] {
        let view = TensorView::new(dtype, t.shape.clone(), raw).unwrap();
        let bytes = serialize([(name.as_str(), view)], None).unwrap();
        let (back, _) = read_safetensors(&bytes).unwrap();
        let b = &back[name];
        assert_eq!(b.shape, t.shape);
        let worst = b
            .data
            .iter()
            .zip(&t.data)
            .map(|(x, y)| (x - y).abs() / y.abs().max(1e-3))
            .fold(0f32, f32::max);
        assert!(worst < tolerance, "{dtype:?}: relative error {worst}");
    }
}

/// `to_f16` on values chosen for the rounding rules: ties go to the even neighbour, the largest
/// float16 and its tie, subnormals, signed zero; and a value float16 cannot hold is an error.
#[test]
fn f16_conversion_rounds_ties_to_even_and_refuses_overflow() {
    use rpin::model::weights::{to_f16, HostTensor};
    let tie = 2f32.powi(-11); // half a float16 step at 1.0
    let cases = [
        (1.0 + tie, 1.0),                       // tie: down to the even 1.0
        (1.0 + 3.0 * tie, 1.0 + 4.0 * tie),     // tie: up to the even 1 + 2^-9
        (1.0 + 1.5 * tie, 1.0 + 2.0 * tie),     // above the tie: up
        (-(1.0 + tie), -1.0),                   // the same, negative
        (65504.0, 65504.0),                     // the largest float16
        (65519.0, 65504.0),                     // just below the tie with infinity
        (2f32.powi(-25), 0.0),                  // tie between 0 and the smallest subnormal
        (3.0 * 2f32.powi(-26), 2f32.powi(-24)), // above it: the smallest subnormal
        (-0.0, -0.0),
        (1e-30, 0.0),
    ];
    let values: Vec<f32> = cases.iter().map(|c| c.0).collect();
    let file = |data: Vec<f32>| {
        let t = HostTensor {
            shape: vec![data.len()],
            data,
        };
        write_safetensors(&[("t".to_string(), t)], BTreeMap::new()).unwrap()
    };
    let (back, _) = read_safetensors(&to_f16(&file(values.clone())).unwrap()).unwrap();
    for (&(x, want), &got) in cases.iter().zip(&back["t"].data) {
        assert_eq!(
            got.to_bits(),
            want.to_bits(),
            "{x:e} gave {got:e}, expected {want:e}"
        );
        let reference = half::f16::from_bits(common::f16_bits(x)).to_f32();
        assert_eq!(
            got.to_bits(),
            reference.to_bits(),
            "{x:e}: the reference rounding disagrees"
        );
    }
    let e = to_f16(&file(vec![1.0, 65520.0])).unwrap_err();
    assert!(e.to_string().contains("beyond float16's range"), "{e}");
}

#[test]
fn nan_weights_are_rejected() {
    let mut t = simb_tensors();
    t.get_mut("bbox_decoder.bias").unwrap().data[0] = f32::NAN;
    let mut m = Rpin::new(&RpinConfig::simb(), 0, &Device::flex()).unwrap();
    let p = mismatch(load_into(&mut m, t).unwrap_err());
    assert!(p[0].contains("bbox_decoder.bias holds NaN"), "{p:?}");
}

#[test]
fn own_format_round_trips_and_refuses_the_wrong_config() {
    let d = Device::flex();
    let mut m = Rpin::new(&RpinConfig::simb_small(), 3, &d).unwrap();
    let bytes = save_bytes(&mut m, BTreeMap::new()).unwrap();
    let mut back = load_bytes(&bytes, Some(&RpinConfig::simb_small()), &d).unwrap();
    let a = rpin::model::weights::export(&mut m);
    let b = rpin::model::weights::export(&mut back);
    assert_eq!(a.len(), b.len());
    for ((na, ta), (nb, tb)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        assert_eq!(ta.data, tb.data, "{na}");
    }
    let e = load_bytes(&bytes, Some(&RpinConfig::simb()), &d).unwrap_err();
    assert!(matches!(e, WeightsError::WrongConfig(_)), "{e}");
    // An official state_dict (no config inside) needs the caller's config.
    let official = std::fs::read(fixture().join("weights.safetensors")).unwrap();
    assert!(load_bytes(&official, None, &d).is_err());
    load_bytes(&official, Some(&RpinConfig::simb()), &d)
        .expect("official state_dict with a config");
    // An rpin file whose stored config is corrupt.
    let (tensors, mut meta) = read_safetensors(&bytes).unwrap();
    meta.insert("rpin_config".into(), "{not json".into());
    let named: Vec<_> = tensors.into_iter().collect();
    let bad = write_safetensors(&named, meta).unwrap();
    let e = load_bytes(&bad, None, &d).unwrap_err();
    assert!(e.to_string().contains("stored config is invalid"), "{e}");
}

#[test]
fn forward_rejects_bad_inputs_with_errors() {
    let d = Device::flex();
    let cfg = RpinConfig::simb_small();
    let m = Rpin::new(&cfg, 0, &d).unwrap();
    let mut b = rpin::bench::dummy_batch(&cfg, 1, &d);
    b.rois[0][1] = f32::NAN;
    let e = m
        .forward(&b, 5, false, None)
        .err()
        .expect("NaN RoI must fail");
    assert!(e.contains("not finite"), "{e}");
    let b = rpin::bench::dummy_batch(&RpinConfig::phyre_small(), 1, &d);
    let e = m
        .forward(&b, 5, false, None)
        .err()
        .expect("wrong history length must fail");
    assert!(e.contains("history frames"), "{e}");
    let b = rpin::bench::dummy_batch(&cfg, 1, &d);
    let e = m
        .forward(&b, 0, false, None)
        .err()
        .expect("a zero-step rollout must fail");
    assert!(e.contains("at least one step"), "{e}");
}

/// The official SimB fixture's weights.
fn official_simb(d: &Device) -> Rpin {
    let official = std::fs::read(fixture().join("weights.safetensors")).unwrap();
    load_bytes(&official, Some(&RpinConfig::simb()), d).unwrap()
}

/// `model`'s predicted boxes, flat, for SimB `windows` (k = 4 frames, `steps` targets).
fn predicted_boxes(
    model: &Rpin,
    set: &rpin::data::simb::SimbSet,
    windows: &[(usize, usize)],
    steps: usize,
    d: &Device,
) -> Vec<f32> {
    let hb = rpin::data::simb::fill_batch(set, windows, &[], 4, steps, 3);
    let (b, _) = rpin::data::to_device(&hb, d);
    let out = model.forward(&b, steps, false, None).unwrap();
    out.boxes
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap()
}

/// Large batches run the SimB interaction networks as unrolled matrices, small ones as convs on
/// states held as columns: both must give the same predictions.
#[test]
fn unrolled_and_conv_interaction_paths_agree() {
    use rpin::data::simb::SimbSet;
    use rpin::sim::simb::SimbConfig;
    let d = Device::flex();
    let model = official_simb(&d);
    let set = SimbSet::generate(&SimbConfig::with_balls(3), 96, 77).unwrap();
    let windows: Vec<(usize, usize)> = (0..96).map(|v| (v, v % 50)).collect();
    let predict = |w: &[(usize, usize)]| predicted_boxes(&model, &set, w, 6, &d);
    let whole = predict(&windows); // 288 state rows: unrolled (from 256, `UNROLL_ROWS`)
    let single: Vec<f32> = windows.iter().flat_map(|w| predict(&[*w])).collect(); // 3 rows: columns
    assert_eq!(whole.len(), single.len());
    let diff = whole
        .iter()
        .zip(&single)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    eprintln!("max |unrolled - conv| = {diff:.2e}");
    assert!(diff < 1e-4, "paths differ by {diff}");
}

/// The rollout spread over the pool's threads (`rollout_in_lanes`: each thread keeps some of
/// the history slots for the whole rollout) predicts exactly what the rollout on one thread
/// does, whatever the number of threads.
#[test]
fn rollout_on_threads_predicts_what_one_thread_does() {
    use rpin::data::simb::SimbSet;
    use rpin::sim::simb::SimbConfig;
    let d = Device::flex();
    let model = official_simb(&d);
    let set = SimbSet::generate(&SimbConfig::with_balls(3), 2, 77).unwrap();
    let on = |threads: usize| -> Vec<f32> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| predicted_boxes(&model, &set, &[(0, 5), (1, 9)], 8, &d))
    };
    let one = on(1);
    for threads in [2, 3, 5] {
        assert_eq!(on(threads), one, "{threads} threads");
    }
}

/// A success probability that saturates to exactly 0 or 1 gives a finite loss and gradient
/// (PyTorch's clamped BCE), never NaN.
#[test]
fn saturated_success_probability_keeps_the_gradient_finite() {
    use burn::tensor::{Tensor, TensorData};
    use rpin::model::loss::{loss, Targets};
    use rpin::model::net::Outputs;
    let d = Device::flex().autodiff();
    let mut cfg = RpinConfig::phyre_small();
    cfg.mask_size = 0;
    cfg.loss.mask_loss_weight = 0.0;
    let t = |v: Vec<f32>, shape: [usize; 4]| Tensor::<4>::from_data(TensorData::new(v, shape), &d);
    for (p, label) in [(1.0f32, 0.0f32), (0.0, 1.0)] {
        let score = Tensor::<1>::from_data(TensorData::new(vec![p], [1]), &d).require_grad();
        let out = Outputs {
            boxes: t(vec![0.5; 2 * 4], [1, 1, 2, 4]),
            masks: None,
            score: Some(score.clone()),
        };
        let tg = Targets {
            boxes: t(vec![0.4; 2 * 4], [1, 1, 2, 4]),
            masks: None,
            valid: Tensor::from_data(TensorData::new(vec![1.0f32, 1.0], [1, 2]), &d),
            seq_label: Some(Tensor::from_data(TensorData::new(vec![label], [1]), &d)),
        };
        let parts = loss(&cfg, &out, &tg, 0, &d).unwrap();
        let l: f32 = parts
            .total
            .clone()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap()[0];
        let g = score.grad(&parts.total.backward()).expect("score gradient");
        let g: f32 = g
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap()[0];
        assert!(
            l.is_finite() && g.is_finite(),
            "p={p}: loss {l}, gradient {g}"
        );
    }
}

/// A mismatch with many problems: the message names a few and counts the rest.
#[test]
fn a_long_mismatch_names_a_few_problems_and_counts_the_rest() {
    let mut t = simb_tensors();
    let names: Vec<String> = t.keys().cloned().collect();
    for n in names {
        let v = t[&n].clone();
        t.insert(format!("adam_m/{n}"), v.clone());
        t.insert(format!("adam_v/{n}"), v);
    }
    let mut m = Rpin::new(&RpinConfig::simb(), 0, &Device::flex()).unwrap();
    let e = load_into(&mut m, t).unwrap_err();
    let text = e.to_string();
    let problems = mismatch(e).len();
    assert!(problems > 100, "{problems}");
    assert!(
        text.contains(&format!("and {} more", problems - 5)),
        "{text}"
    );
    assert!(text.len() < 1000, "{} bytes: {text}", text.len());
}
