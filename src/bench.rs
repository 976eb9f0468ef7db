//! Timings for `rpin bench model` and `rpin bench train`; the model timings also run in wasm
//! (`benchModel` in the page's module, `scripts/bench-wasm.mjs` under Node).

#[cfg(feature = "native")]
use std::time::Instant;

use burn::tensor::{Device, Tensor, TensorData};

use crate::model::{Batch, Rpin, RpinConfig};

/// Milliseconds on a monotonic clock (`performance.now()` in wasm, where std has no clock).
fn now_ms() -> f64 {
    #[cfg(target_arch = "wasm32")]
    {
        use wasm_bindgen::JsCast;
        js_sys::Reflect::get(&js_sys::global(), &"performance".into())
            .ok()
            .and_then(|p| p.dyn_into::<web_sys::Performance>().ok())
            .map(|p| p.now())
            .unwrap_or_else(js_sys::Date::now)
    }
    #[cfg(not(target_arch = "wasm32"))]
    {
        use std::sync::OnceLock;
        static START: OnceLock<std::time::Instant> = OnceLock::new();
        START
            .get_or_init(std::time::Instant::now)
            .elapsed()
            .as_secs_f64()
            * 1e3
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn sync(t: Tensor<4>) {
    let _ = t.into_data();
}

/// A batch-1 input of the config's shape with boxes spread over the image.
pub fn dummy_batch(cfg: &RpinConfig, batch: usize, device: &Device) -> Batch {
    let (n, o) = (cfg.input_size, cfg.max_num_objs);
    let (h, w) = (cfg.input_height, cfg.input_width);
    let pixels = batch * n * cfg.image_channels * h * w;
    let data: Vec<f32> = (0..pixels)
        .map(|i| ((i * 7919) % 255) as f32 / 255.0)
        .collect();
    let images: Tensor<5> = Tensor::from_data(
        TensorData::new(data, [batch, n, cfg.image_channels, h, w]),
        device,
    );
    let mut boxes = Vec::new();
    for _ in 0..batch * n {
        for k in 0..o {
            let x = (k as f32 + 0.5) * w as f32 / o as f32;
            let y = h as f32 / 2.0;
            boxes.extend([x - 4.0, y - 4.0, x + 4.0, y + 4.0]);
        }
    }
    Batch::new(images, &boxes, &vec![1.0; batch * o], o)
}

/// What `rpin bench model` times: SimB (k = 4) for T = 20 steps, PHYRE (k = 1) for T = 10.
pub fn model_benchmarks() -> [(RpinConfig, usize); 2] {
    [(RpinConfig::simb(), 20), (RpinConfig::phyre(), 10)]
}

#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct ModelTimes {
    pub backbone_ms: f64,
    pub step_ms: f64,
    pub rollout_ms: f64,
}

/// Batch-1 eval timings: encoder (backbone + RoIAlign + roi2state), one rollout step (the
/// `steps`-step prediction's extra time over a 1-step one, per extra step), and the whole
/// prediction for `steps` steps.
pub fn model_times(
    cfg: &RpinConfig,
    steps: usize,
    reps: usize,
    device: &Device,
) -> Result<ModelTimes, String> {
    let model = Rpin::new(cfg, 0, device)?;
    let batch = dummy_batch(cfg, 1, device);
    let mut enc = Vec::new();
    let mut full = Vec::new();
    let mut one = Vec::new();
    for _ in 0..reps + 1 {
        let t0 = now_ms();
        sync(model.encode(&batch, false, None));
        enc.push(now_ms() - t0);
        let t0 = now_ms();
        let out = model.forward(&batch, 1, false, None)?;
        sync(out.boxes);
        one.push(now_ms() - t0);
        let t0 = now_ms();
        let out = model.forward(&batch, steps, false, None)?;
        sync(out.boxes);
        full.push(now_ms() - t0);
    }
    let (e, o, f) = (median(enc), median(one), median(full));
    Ok(ModelTimes {
        backbone_ms: e,
        step_ms: ((f - o) / (steps.max(2) - 1) as f64).max(0.0),
        rollout_ms: f,
    })
}

#[cfg(feature = "native")]
pub struct TrainTimes {
    pub samples_per_s: f64,
    pub data_ms: f64,
    /// Forward pass and loss; with replicas, the whole step (backward passes and Adam too).
    pub forward_ms: f64,
    /// The backward pass, where one device runs the whole step.
    pub backward_ms: Option<f64>,
    /// Adam, where one device runs the whole step (with replicas it is in `forward_ms`).
    pub optim_ms: f64,
}

/// A batch of the config's shapes with random content (images, boxes, targets, masks and
/// labels), as the official code is timed: PHYRE samples need simulated tasks.
#[cfg(feature = "native")]
fn synthetic_batch(cfg: &RpinConfig, batch: usize, step: u64) -> crate::data::HostBatch {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(step);
    let (k, t, o) = (cfg.input_size, cfg.pred_size_train, cfg.max_num_objs);
    let (h, w) = (cfg.input_height, cfg.input_width);
    let mut uniform = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    let images = uniform(batch * k * 3 * h * w, 0.0, 1.0);
    let boxes = uniform(batch * k * o * 2, 8.0, w as f32 - 24.0)
        .chunks(2)
        .flat_map(|c| [c[0], c[1], c[0] + 16.0, c[1] + 16.0])
        .collect();
    let targets = uniform(batch * t * o * 4, 0.0, 1.0);
    let m = cfg.mask_size;
    let masks = if cfg.has_mask() {
        uniform(batch * t * o * m * m, 0.0, 1.0)
            .into_iter()
            .map(|v| if v > 0.5 { 1.0 } else { 0.0 })
            .collect()
    } else {
        vec![]
    };
    let labels = if cfg.has_classifier() {
        uniform(batch, 0.0, 1.0)
            .into_iter()
            .map(|v| if v > 0.5 { 1.0 } else { 0.0 })
            .collect()
    } else {
        vec![]
    };
    crate::data::HostBatch {
        batch,
        k,
        t,
        objects: o,
        height: h,
        width: w,
        images,
        boxes,
        targets,
        valid: vec![1.0; batch * o],
        masks,
        labels,
    }
}

/// Training-step timings on batches of `batch` samples: SimB videos for SimB configs, random
/// content of the right shapes for PHYRE ones. `parts` > 1: the batch split over that many
/// single-threaded CPU replicas, as `train` runs them.
#[cfg(feature = "native")]
pub fn train_times(
    cfg: &RpinConfig,
    batch: usize,
    steps: u64,
    inner: &Device,
    parts: usize,
) -> Result<TrainTimes, String> {
    use crate::data::simb::{fill_batch, SimbSet, TRAIN_SEED};
    use crate::data::to_device;
    use crate::model::loss::loss;
    use crate::sim::simb::SimbConfig;
    use crate::train::parallel;
    use crate::train::{optim, step_windows};
    let device = inner.clone().autodiff();
    let mut model = Rpin::new(cfg, 0, &device)?;
    let mut adam = optim::Adam::new(cfg.solver.weight_decay as f32);
    let mut replicas = (1..parts)
        .map(|_| parallel::Replica::new(Rpin::new(cfg, 0, &device)?, device.clone(), true))
        .collect::<Result<Vec<_>, String>>()?;
    let main_pool = (parts > 1).then(parallel::single_thread_pool).transpose()?;
    parallel::broadcast(&mut model, &mut replicas);
    let (k, t) = (cfg.input_size, cfg.pred_size_train);
    // SimB videos only where they are used: PHYRE configs time random batches.
    let sim_cfg = SimbConfig::with_balls(cfg.max_num_objs);
    let set = SimbSet::generate(&sim_cfg, if cfg.is_phyre() { 0 } else { 20 }, TRAIN_SEED)
        .map_err(|e| e.to_string())?;
    let windows = set.windows(k, t);
    let (mut d, mut f, mut b, mut o, mut total) = (vec![], vec![], vec![], vec![], 0.0);
    for step in 0..steps + 1 {
        let t0 = Instant::now();
        let hb = if cfg.is_phyre() {
            synthetic_batch(cfg, batch, step)
        } else {
            let (w, fl) = step_windows(0, step, &windows, batch, true, true);
            fill_batch(&set, &w, &fl, k, t, cfg.max_num_objs)
        };
        let iteration = step * batch as u64;
        let (t1, t2, t3);
        if parts > 1 {
            t1 = Instant::now();
            let main = parallel::Main {
                model: &mut model,
                device: &device,
                pool: main_pool.as_ref(),
            };
            parallel::step(main, &mut replicas, &mut adam, &hb, 1e-4, iteration, t)?;
            t2 = Instant::now();
            t3 = t2;
        } else {
            let (bt, tg) = to_device(&hb, &device);
            t1 = Instant::now();
            let out = model.forward(&bt, t, true, None)?;
            let parts = loss(cfg, &out, &tg, iteration, &device)?;
            let _ = parts.total.clone().detach().into_data();
            t2 = Instant::now();
            let grads = parts.total.backward();
            t3 = Instant::now();
            adam.step(&mut model, &grads, 1e-4);
        }
        model.sync();
        let t4 = Instant::now();
        if step > 0 {
            d.push((t1 - t0).as_secs_f64() * 1e3);
            f.push((t2 - t1).as_secs_f64() * 1e3);
            b.push((t3 - t2).as_secs_f64() * 1e3);
            o.push((t4 - t3).as_secs_f64() * 1e3);
            total += (t4 - t0).as_secs_f64();
        }
    }
    Ok(TrainTimes {
        samples_per_s: (steps as usize * batch) as f64 / total,
        data_ms: median(d),
        forward_ms: median(f),
        backward_ms: (parts <= 1).then(|| median(b)),
        optim_ms: median(o),
    })
}

/// SimB generation speed (paper config, one thread) over about `secs` seconds, in videos per
/// second.
pub fn simb_videos_per_sec(secs: f64) -> f64 {
    let cfg = crate::sim::simb::SimbConfig::paper();
    let start = now_ms();
    let mut n = 0u64;
    loop {
        let v = crate::sim::simb::generate(&cfg, crate::sim::simb::video_seed(0xBE9C, n));
        std::hint::black_box(&v);
        n += 1;
        let el = (now_ms() - start) / 1e3;
        if el >= secs {
            return n as f64 / el;
        }
    }
}

/// Single-core PHYRE sandbox throughput (`rpin bench sim`).
#[cfg(feature = "native")]
pub mod phyre {
    use std::time::Instant;

    use crate::sim::phyre::{default_actions, load_tasks, simulate_with, SimParams, Status};
    use crate::sim::SimError;

    /// Result of [`bench_sim`].
    #[derive(Debug, Clone, PartialEq)]
    pub struct BenchResult {
        pub actions: usize,
        pub invalid: usize,
        pub solved: usize,
        /// Wall-clock seconds.
        pub seconds: f64,
        /// CPU seconds of the benchmarking thread (Linux `/proc/thread-self/schedstat`),
        /// when available: the per-core figure on a shared machine.
        pub cpu_seconds: Option<f64>,
        pub steps_computed: u64,
    }

    impl BenchResult {
        /// Actions per second of one core: CPU time when known, else wall time.
        pub fn actions_per_s(&self) -> f64 {
            self.actions as f64 / self.cpu_seconds.unwrap_or(self.seconds)
        }
    }

    /// CPU time of the calling thread in seconds (Linux), if readable.
    pub fn thread_cpu_seconds() -> Option<f64> {
        let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
        let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
        Some(ns * 1e-9)
    }

    impl std::fmt::Display for BenchResult {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            let t = self.cpu_seconds.unwrap_or(self.seconds);
            writeln!(
                f,
                "actions {} (invalid {}, solved {}): wall {:.3} s ({:.1} actions/s), cpu {}; {} world steps ({:.0} steps/s)",
                self.actions,
                self.invalid,
                self.solved,
                self.seconds,
                self.actions as f64 / self.seconds,
                self.cpu_seconds.map_or("n/a".to_string(), |c| format!("{c:.3} s")),
                self.steps_computed,
                self.steps_computed as f64 / t
            )?;
            write!(f, "phyre_actions_per_s {:.1}", self.actions_per_s())
        }
    }

    /// Simulate `n` (task, action) pairs on the calling thread (one core): action i of the
    /// default set on task `(i % 25) * 100 + (i / 25) % 100` (every template in
    /// turn), each run to its verdict; invalid actions included.
    pub fn bench_sim(n: usize, params: &SimParams) -> Result<BenchResult, SimError> {
        let tasks = load_tasks()?;
        let acts = default_actions();
        let c0 = thread_cpu_seconds();
        let t0 = Instant::now();
        let (mut invalid, mut solved, mut steps) = (0, 0, 0u64);
        for i in 0..n {
            let task = &tasks.tasks[((i % 25) * 100 + (i / 25) % 100) % tasks.len()];
            let o = simulate_with(task, Some(acts[i % acts.len()]), 1, false, params)?;
            steps += o.steps_computed as u64;
            match o.status {
                Status::InvalidInput => invalid += 1,
                Status::Solved => solved += 1,
                Status::NotSolved => {}
            }
        }
        let seconds = t0.elapsed().as_secs_f64();
        let cpu_seconds = match (c0, thread_cpu_seconds()) {
            (Some(a), Some(b)) if b > a => Some(b - a),
            _ => None,
        };
        Ok(BenchResult {
            actions: n,
            invalid,
            solved,
            seconds,
            cpu_seconds,
            steps_computed: steps,
        })
    }
}
