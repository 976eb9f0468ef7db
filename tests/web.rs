//! The page's wasm surface, run in wasm by
//! `wasm-pack test --node --release -- --no-default-features --features web`:
//! weights from bytes, SimB predictions, error paths, the official SimB parity fixture on the
//! CPU backend, and SimB determinism against the native value (checked natively below too).

/// `trajectory_hash` of the paper config's video from seed 0 (3 balls, 100 frames), the same
/// natively and in wasm.
const SIMB_SEED0_HASH: u64 = 0x4a3f_d22a_237b_5684;

#[cfg(not(target_arch = "wasm32"))]
#[test]
fn native_trajectory_hash_matches_the_wasm_constant() {
    use rpin::sim::simb::{generate, trajectory_hash, SimbConfig};
    let v = generate(&SimbConfig::paper(), 0).unwrap();
    assert_eq!(
        trajectory_hash(&v),
        SIMB_SEED0_HASH,
        "native hash {:#018x}",
        trajectory_hash(&v)
    );
}

#[cfg(target_arch = "wasm32")]
mod wasm {
    use super::SIMB_SEED0_HASH;
    use burn::tensor::{Device, Tensor, TensorData};
    use js_sys::{Float32Array, Promise};
    use rpin::model::weights::{load_into, read_safetensors};
    use rpin::model::{Batch, Rpin, RpinConfig};
    use rpin::sim::simb::{generate, trajectory_hash, SimbConfig};
    use rpin::web::{self, Model};
    use wasm_bindgen::JsValue;
    use wasm_bindgen_futures::JsFuture;
    use wasm_bindgen_test::*;

    const WEIGHTS: &[u8] = include_bytes!("fixtures/simb_seed0/weights.safetensors");
    const IO: &[u8] = include_bytes!("fixtures/simb_seed0/io.safetensors");
    const CONFIG: &[u8] = include_bytes!("fixtures/simb_seed0/config.json");

    fn message(e: JsValue) -> String {
        js_sys::Error::from(e).message().into()
    }

    async fn resolve(p: Promise) -> Result<Vec<f32>, String> {
        JsFuture::from(p)
            .await
            .map(|v| Float32Array::from(v).to_vec())
            .map_err(message)
    }

    /// io.safetensors tensors as f32 (int64 widened), by name.
    fn io(name: &str) -> (Vec<usize>, Vec<f32>) {
        use safetensors::{Dtype, SafeTensors};
        let st = SafeTensors::deserialize(IO).expect("io.safetensors");
        let v = st.tensor(name).expect(name);
        let raw = v.data();
        let data = match v.dtype() {
            Dtype::F32 => raw
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            Dtype::I64 => raw
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f32)
                .collect(),
            d => panic!("{name}: dtype {d:?}"),
        };
        (v.shape().to_vec(), data)
    }

    fn scene_history(balls: usize, seed: u32, k: usize) -> (Vec<f32>, Vec<f32>) {
        let s = json(web::simb_scene(balls, seed));
        let pos: Vec<f32> = s["positions"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|p| {
                p.as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap() as f32)
            })
            .collect();
        let cue = s["cue"].as_u64().unwrap() as usize;
        let mut vel = vec![0f32; 2 * balls];
        vel[2 * cue] = s["velocity"][0].as_f64().unwrap() as f32;
        vel[2 * cue + 1] = s["velocity"][1].as_f64().unwrap() as f32;
        let video = web::simb_simulate(&pos, &vel, k + 20).unwrap().to_vec();
        (video[..k * balls * 2].to_vec(), video)
    }

    #[wasm_bindgen_test]
    fn simb_determinism_matches_native() {
        let v = generate(&SimbConfig::paper(), 0).unwrap();
        assert_eq!(
            trajectory_hash(&v),
            SIMB_SEED0_HASH,
            "wasm hash {:#018x}",
            trajectory_hash(&v)
        );
        assert_eq!(
            web::simb_trajectory_hash(3, 0).unwrap(),
            format!("{SIMB_SEED0_HASH:016x}")
        );
    }

    #[wasm_bindgen_test]
    fn simb_parity_on_cpu_backend() {
        let device = Device::flex();
        let cfg_json: serde_json::Value = serde_json::from_slice(CONFIG).unwrap();
        let cfg = RpinConfig::from_fixture_json(&cfg_json).unwrap();
        let (tensors, _) = read_safetensors(WEIGHTS).unwrap();
        let mut model = Rpin::new(&cfg, 0, &device).unwrap();
        load_into(&mut model, tensors).unwrap();
        let (ishape, images) = io("images");
        let (rshape, rois) = io("rois");
        let (_, g_idx) = io("g_idx");
        let g_idx: Vec<i64> = g_idx.iter().map(|&x| x as i64).collect();
        let s: [usize; 5] = ishape.try_into().unwrap();
        let images = Tensor::<5>::from_data(TensorData::new(images, s), &device);
        let batch = Batch::from_official(images, &rois, &g_idx, rshape[2]).unwrap();
        let out = model
            .forward(&batch, cfg.pred_size_test, false, None)
            .unwrap();
        let ours = out
            .boxes
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap();
        let (oshape, theirs) = io("out_boxes");
        assert_eq!(ours.len(), theirs.len(), "out_boxes {oshape:?}");
        let max = ours
            .iter()
            .zip(&theirs)
            .map(|(a, b)| (a - b).abs())
            .fold(
                0f32,
                |m, d| if d.is_nan() { f32::INFINITY } else { m.max(d) },
            );
        assert!(max <= 1e-4, "out_boxes max abs diff {max:e} > 1e-4");
    }

    #[wasm_bindgen_test]
    async fn loads_weights_and_predicts_a_scene() {
        let model = Model::load_cpu(WEIGHTS, "simb").map_err(message).unwrap();
        assert_eq!(model.backend(), "cpu");
        let k = model.history_frames();
        assert_eq!(k, 4);
        for balls in [3usize, 6] {
            let (history, _) = scene_history(balls, 7, k);
            let p = resolve(model.predict_simb(&history, balls, 20))
                .await
                .unwrap();
            assert_eq!(p.len(), 20 * balls * 2);
            assert!(p.iter().all(|x| x.is_finite()));
            // Same input, same output.
            let q = resolve(model.predict_simb(&history, balls, 20))
                .await
                .unwrap();
            assert_eq!(p, q);
        }
    }

    #[wasm_bindgen_test]
    fn corrupt_weights_are_errors() {
        for (what, bytes) in [
            ("empty", &b""[..]),
            ("text", &b"definitely not weights"[..]),
            ("cut short", &WEIGHTS[..WEIGHTS.len() / 2]),
            ("header only", &WEIGHTS[..64]),
        ] {
            let e = Model::load_cpu(bytes, "simb").err().map(message);
            assert!(e.is_some(), "{what}: loaded");
            assert!(!e.unwrap().is_empty(), "{what}: empty message");
        }
        // Garbage in the middle of the tensor data is caught when it is not finite.
        let mut bad = WEIGHTS.to_vec();
        let n = bad.len();
        for b in &mut bad[n - 4096..] {
            *b = 0xff;
        }
        let e = Model::load_cpu(&bad, "simb").err().map(message).unwrap();
        assert!(e.contains("NaN") || e.contains("infinite"), "{e}");
        // A known preset of another architecture is refused.
        let e = Model::load_cpu(WEIGHTS, "phyre")
            .err()
            .map(message)
            .unwrap();
        assert!(!e.is_empty());
        let e = Model::load_cpu(WEIGHTS, "no-such-model")
            .err()
            .map(message)
            .unwrap();
        assert!(e.contains("unknown config"), "{e}");
    }

    #[wasm_bindgen_test]
    async fn invalid_inputs_are_errors() {
        let model = Model::load_cpu(WEIGHTS, "simb").unwrap();
        let (history, _) = scene_history(3, 1, 4);
        let mut nan = history.clone();
        nan[5] = f32::NAN;
        let mut far = history.clone();
        far[0] = 1e6;
        let cases: Vec<(&str, Vec<f32>, usize, usize)> = vec![
            ("NaN", nan, 3, 20),
            ("off the table", far, 3, 20),
            ("short", history[..10].to_vec(), 3, 20),
            ("zero steps", history.clone(), 3, 0),
            ("too many steps", history.clone(), 3, 100_000),
            ("one ball", history[..8].to_vec(), 1, 20),
            ("too many balls", vec![10.0; 4 * 2 * 1000], 1000, 20),
        ];
        for (what, h, balls, steps) in cases {
            let r = resolve(model.predict_simb(&h, balls, steps)).await;
            assert!(r.is_err(), "{what}: predicted");
        }
        // The simulator's checks come back as errors too.
        assert!(
            web::simb_simulate(&[f32::NAN, 1.0, 10.0, 10.0, 20.0, 20.0], &[0.0; 6], 10).is_err()
        );
        assert!(web::simb_simulate(&[10.0, 10.0, 10.5, 10.0, 30.0, 30.0], &[0.0; 6], 10).is_err());
        assert!(web::simb_simulate(
            &[10.0, 10.0, 20.0, 20.0, 30.0, 30.0],
            &[1e9, 0.0, 0.0, 0.0, 0.0, 0.0],
            10
        )
        .is_err());
        assert!(web::simb_simulate(&[10.0, 10.0, 20.0, 20.0, 30.0], &[0.0; 5], 10).is_err());
        assert!(web::simb_simulate(&[10.0, 10.0, 20.0, 20.0, 30.0, 30.0], &[0.0; 6], 0).is_err());
        assert!(web::simb_scene(1, 0).is_err());
        assert!(web::simb_scene(100, 0).is_err());
        assert!(web::simb_frame_rgba(&[f32::INFINITY, 0.0, 1.0, 1.0]).is_err());
        // The model still works after all of that.
        let p = resolve(model.predict_simb(&history, 3, 5)).await.unwrap();
        assert_eq!(p.len(), 5 * 3 * 2);
    }

    #[wasm_bindgen_test]
    async fn webgpu_is_refused_cleanly_without_a_gpu() {
        // Node offers no WebGPU adapter: loading must fail with a message, not a panic.
        let r = Model::load_webgpu(WEIGHTS.to_vec(), "simb".into()).await;
        assert!(r.is_err());
        assert!(!message(r.err().unwrap()).is_empty());
    }

    #[wasm_bindgen_test]
    fn scene_and_frame() {
        let s = json(web::simb_scene(4, 3));
        assert_eq!(s["balls"], 4);
        assert_eq!(s["positions"].as_array().unwrap().len(), 4);
        let img = web::simb_frame_rgba(&[10.0, 10.0, 30.0, 30.0, 50.0, 50.0]).unwrap();
        assert_eq!(img.length(), 64 * 64 * 4);
    }

    fn json(s: Result<JsValue, JsValue>) -> serde_json::Value {
        serde_wasm_bindgen::from_value(s.map_err(message).unwrap()).unwrap()
    }

    /// A valid action for `task`, found on a coarse grid.
    fn valid_action(task: &str) -> (f32, f32, f32) {
        for i in 0..20 {
            for j in 0..20 {
                let (x, y) = (0.05 + 0.045 * i as f32, 0.95 - 0.045 * j as f32);
                if json(web::phyre_ball(task, x, y, 0.3))["valid"] == true {
                    return (x, y, 0.3);
                }
            }
        }
        panic!("no valid action for {task}");
    }

    #[wasm_bindgen_test]
    fn phyre_tasks_scenes_and_simulation() {
        let t = json(web::phyre_tasks());
        let templates = t["templates"].as_array().unwrap();
        assert_eq!(templates.len(), 25);
        let id = templates[0]["tasks"][0].as_str().unwrap().to_string();
        let scene = json(web::phyre_scene(&id));
        assert_eq!(scene["task_id"], id.as_str());
        assert_eq!(scene["red"].as_array().unwrap().len(), 3);
        assert!(scene["bodies"].as_array().unwrap().len() >= 5);
        let (x, y, r) = valid_action(&id);
        let sim = json(web::phyre_simulate(&id, x, y, r, 6));
        let status = sim["status"].as_str().unwrap();
        assert!(status == "solved" || status == "not solved", "{status}");
        let frames = sim["frames"].as_array().unwrap();
        assert!(!frames.is_empty());
        let objects = sim["objects"].as_array().unwrap().len();
        let boxes = sim["boxes"].as_array().unwrap();
        assert_eq!(boxes.len(), frames.len().div_ceil(10));
        assert_eq!(boxes[0].as_array().unwrap().len(), objects);
        // The same action gives the same run.
        assert_eq!(sim, json(web::phyre_simulate(&id, x, y, r, 6)));
        // Bad input: typed errors; impossible placements: a status.
        assert!(web::phyre_scene("99999:999").is_err());
        assert!(web::phyre_ball(&id, f32::NAN, 0.5, 0.5).is_err());
        assert!(web::phyre_simulate(&id, 0.5, f32::INFINITY, 0.5, 6).is_err());
        assert!(web::phyre_simulate(&id, x, y, r, 0).is_err());
        assert!(web::phyre_simulate(&id, x, y, r, 7).is_err());
        assert_eq!(json(web::phyre_ball(&id, 1.5, 0.5, 0.5))["valid"], false);
        assert_eq!(
            json(web::phyre_simulate(&id, 0.0, 0.0, 1.0, 6))["status"],
            "invalid"
        );
    }

    #[wasm_bindgen_test]
    async fn phyre_prediction_with_an_untrained_small_model() {
        let bytes = web::untrained_weights("phyre-small", 3)
            .map_err(message)
            .unwrap();
        let model = Model::load_cpu(&bytes, "").map_err(message).unwrap();
        assert_eq!(model.history_frames(), 1);
        let id = json(web::phyre_tasks())["templates"][2]["tasks"][5]
            .as_str()
            .unwrap()
            .to_string();
        let (x, y, r) = valid_action(&id);
        let objects = json(web::phyre_simulate(&id, x, y, r, 60))["objects"]
            .as_array()
            .unwrap()
            .len();
        let out = JsFuture::from(model.predict_phyre(&id, x, y, r, 10))
            .await
            .map_err(message)
            .unwrap();
        let boxes =
            Float32Array::from(js_sys::Reflect::get(&out, &"boxes".into()).unwrap()).to_vec();
        let score = js_sys::Reflect::get(&out, &"score".into())
            .unwrap()
            .as_f64()
            .unwrap();
        assert_eq!(boxes.len(), 10 * objects * 4);
        assert!(boxes.iter().all(|v| v.is_finite()));
        assert!((0.0..=1.0).contains(&score), "score {score}");
        // Wrong inputs are errors, not panics.
        assert!(JsFuture::from(model.predict_phyre(&id, 0.0, 0.0, 1.0, 10))
            .await
            .is_err());
        assert!(JsFuture::from(model.predict_phyre("nope", x, y, r, 10))
            .await
            .is_err());
        assert!(JsFuture::from(model.predict_phyre(&id, f32::NAN, y, r, 10))
            .await
            .is_err());
        assert!(JsFuture::from(model.predict_phyre(&id, x, y, r, 0))
            .await
            .is_err());
        // The classifier needs at least 9 steps.
        assert!(JsFuture::from(model.predict_phyre(&id, x, y, r, 3))
            .await
            .is_err());
        // The planning loop: every candidate scored, then tried in ranked order.
        let mut solver = web::PhyreSolver::new(&model, &id, 25)
            .map_err(message)
            .unwrap();
        let n = solver.candidates().length() as usize / 6;
        assert!(n > 0 && n <= 25);
        assert!(
            solver.attempt_next(100).is_err(),
            "attempts need every score"
        );
        let mut scored = 0;
        while scored < n {
            scored = solver.score_next(10).map_err(message).unwrap().length() as usize;
        }
        let (mut attempts, mut solved) = (0, false);
        loop {
            let a = solver.attempt_next(5).map_err(message).unwrap();
            if a.is_undefined() {
                break;
            }
            assert!(!solved, "no attempt after the task is solved");
            let a: serde_json::Value = serde_wasm_bindgen::from_value(a).unwrap();
            attempts += 1;
            assert_eq!(a["attempt"], attempts);
            solved = a["solved"].as_bool().unwrap();
            assert_eq!(a["auccess"].as_f64().unwrap() > 0.0, solved);
        }
        assert!(attempts == n.min(5) || (solved && attempts < n.min(5)));
        let simb = Model::load_cpu(WEIGHTS, "simb").unwrap();
        assert!(web::PhyreSolver::new(&simb, &id, 25).is_err());
        // A PHYRE model refuses a SimB table and the SimB model refuses PHYRE.
        let (history, _) = scene_history(3, 1, 1);
        assert!(resolve(model.predict_simb(&history, 3, 5)).await.is_err());
        assert!(JsFuture::from(simb.predict_phyre(&id, x, y, r, 10))
            .await
            .is_err());
    }

    fn goal(text: &str) -> JsValue {
        js_sys::JSON::parse(text).unwrap()
    }

    #[wasm_bindgen_test]
    fn shot_planner_scores_every_strike_and_plays_the_best() {
        let model = Model::load_cpu(WEIGHTS, "simb").map_err(message).unwrap();
        let (video, _) = scene_history(3, 5, 1);
        let mut p = web::SimbPlanner::new(&model, &video, 0)
            .map_err(message)
            .unwrap();
        assert_eq!(p.strikes().length(), 120);
        let hitting = r#"{"kind": "hitting", "within": 50}"#;
        assert!(p.best(goal(hitting)).unwrap().is_undefined());
        let mut n = 0;
        while n < 60 {
            let m = p.predict_next(25).map_err(message).unwrap();
            assert!(m > n && m <= 60);
            n = m;
        }
        let target = r#"{"kind": "target", "at": [[1, [30.0, 20.0]]], "step": 40}"#;
        for (g, reached) in [(hitting, 0.5), (target, 4.0)] {
            let costs = p.costs(goal(g)).map_err(message).unwrap().to_vec();
            assert_eq!(costs.len(), 60);
            assert!(costs.iter().all(|c| c.is_finite()));
            let best: serde_json::Value =
                serde_wasm_bindgen::from_value(p.best(goal(g)).unwrap()).unwrap();
            let min = costs.iter().copied().fold(f32::INFINITY, f32::min);
            let chosen = best["candidate"].as_u64().unwrap() as usize;
            assert_eq!(costs[chosen], min, "{g}: the best-scored strike is chosen");
            let measure = best["measure"].as_f64().unwrap();
            let success = best["success"].as_bool().unwrap();
            if g == hitting {
                assert_eq!(success, measure > reached);
            } else {
                assert_eq!(success, measure <= reached);
            }
        }
        for bad in [
            r#"{"kind": "target", "at": [[3, [1.0, 1.0]]], "step": 40}"#,
            r#"{"kind": "target", "at": [], "step": 40}"#,
            r#"{"kind": "target", "at": [[1, [1.0, 1.0]]], "step": 0}"#,
            r#"{"kind": "hitting", "within": 51}"#,
            r#"{"kind": "nope"}"#,
            r#"{"within": 5}"#,
        ] {
            assert!(p.costs(goal(bad)).is_err(), "{bad}");
            assert!(p.best(goal(bad)).is_err(), "{bad}");
        }
        assert!(web::SimbPlanner::new(&model, &video, 3).is_err());
        assert!(web::SimbPlanner::new(&model, &[f32::NAN; 6], 0).is_err());
        assert!(web::SimbPlanner::new(&model, &video[..5], 0).is_err());
        let phyre =
            Model::load_cpu(&web::untrained_weights("phyre-small", 1).unwrap(), "").unwrap();
        assert!(web::SimbPlanner::new(&phyre, &video, 0).is_err());
    }
}
