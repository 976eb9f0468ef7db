//! Native training: resumable, checkpointed, logged. SimB data comes from the sandbox.

pub mod checkpoint;
pub mod optim;
pub mod parallel;
pub mod plot;
pub mod settings;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Instant;

use burn::tensor::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::data::phyre::{fill_batch as phyre_batch, GenSettings, PhyreSample, PhyreSet};
use crate::data::simb::{fill_batch, fill_batch_of, isolated_balls, SimbSet, TRAIN_SEED};
use crate::data::{to_device, HostBatch};
use crate::device::Backend;
use crate::device::DeviceSpec;
use crate::model::{Rpin, RpinConfig};
use crate::sim::simb::SimbConfig;

/// Every setting of a run; stored in its checkpoints so `--resume` continues the same run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunSettings {
    pub model: RpinConfig,
    pub steps: u64,
    pub batch: usize,
    pub seed: u64,
    /// SimB: videos generated for training and validation. PHYRE: tasks of the fold's train
    /// and dev splits used (0: all).
    pub train_videos: usize,
    pub val_videos: usize,
    /// PHYRE only: `ball_within_template` or `ball_cross_template`.
    #[serde(default)]
    pub setup: String,
    /// Weights file the run starts from instead of a random initialisation.
    #[serde(default)]
    pub init: Option<PathBuf>,
    /// PHYRE only: solved (and as many unsolved) training samples per task.
    #[serde(default = "default_samples_per_task")]
    pub samples_per_task: usize,
    /// SimB only: the share of batches that leave out of the objects one ball that touches no
    /// other in the window, so that the model learns what a distant partner adds (nothing), and
    /// carries over to more balls than it was trained on.
    #[serde(default)]
    pub partner_drop: f64,
}

fn default_samples_per_task() -> usize {
    crate::data::phyre::DEFAULT_SOLVED_PER_TASK
}

impl RunSettings {
    pub fn max_iters(&self) -> u64 {
        self.model.solver.max_iters
    }
}

/// How near (pixels) two balls may pass and still count as not touching, for `partner_drop`.
const DROP_MARGIN: f32 = 2.0;
/// Seed offset of the `partner_drop` draws, apart from the windows' own.
const DROP_STREAM: u64 = 0x9e37_79b9_7f4a_7c15;

/// Validation split seed: disjoint from the training and test seeds.
pub const VAL_SEED: u64 = 1_500;

pub struct Progress {
    pub step: u64,
    pub loss: f32,
    pub samples_per_s: f64,
}

/// A training window: (video, first frame).
pub type Window = (usize, usize);
/// (horizontal, vertical) flip of one sample.
pub type Flips = (bool, bool);

/// The random stream of one training step: a pure function of the run's seed and the step.
fn step_rng(seed: u64, step: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9).wrapping_add(step))
}

/// The windows and flips of step `step`: a pure function of the seed and the step, so a
/// resumed run sees exactly the batches it would have seen.
pub fn step_windows<W: Clone>(
    seed: u64,
    step: u64,
    windows: &[W],
    batch: usize,
    flip_h: bool,
    flip_v: bool,
) -> (Vec<W>, Vec<Flips>) {
    let mut rng = step_rng(seed, step);
    let w = (0..batch)
        .map(|_| windows[rng.random_range(0..windows.len())].clone())
        .collect();
    let f = (0..batch)
        .map(|_| {
            (
                flip_h && rng.random_bool(0.5),
                flip_v && rng.random_bool(0.5),
            )
        })
        .collect();
    (w, f)
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .ok()
        .and_then(|v| v.first().copied())
        .unwrap_or(f32::NAN)
}

/// Mean position error x1000 on [0, T] of the validation windows (eval mode), as the
/// official evaluator's `p_1`.
pub fn validate(model: &Rpin, set: &SimbSet, t: usize, device: &Device) -> f64 {
    let cfg = &model.cfg;
    let k = cfg.input_size;
    let windows: Vec<(usize, usize)> = set.windows(k, t).into_iter().step_by(37).take(64).collect();
    let batches = windows
        .chunks(16)
        .map(|chunk| Ok(fill_batch(set, chunk, &[], k, t, cfg.max_num_objs)));
    error_and_accuracy(model, batches, t, device).map_or(f64::NAN, |(e, _)| e)
}

/// PHYRE validation on dev samples: mean position error x1000 on [0, T] and, with a
/// classifier, its accuracy.
pub fn validate_phyre(
    model: &Rpin,
    set: &PhyreSet,
    t: usize,
    device: &Device,
) -> Result<(f64, Option<f64>), String> {
    let picked: Vec<&PhyreSample> = set.samples.iter().take(64).collect();
    let batches = picked
        .chunks(16)
        .map(|chunk| phyre_batch(chunk, t, model.cfg.max_num_objs).map_err(|e| e.to_string()));
    error_and_accuracy(model, batches, t, device)
}

/// Mean position error x1000 over `t` steps of the batches' samples and, with a classifier,
/// the fraction of samples whose success it predicts right.
fn error_and_accuracy(
    model: &Rpin,
    batches: impl Iterator<Item = Result<HostBatch, String>>,
    t: usize,
    device: &Device,
) -> Result<(f64, Option<f64>), String> {
    let (mut sum, mut steps, mut samples, mut right) = (0.0, 0usize, 0usize, 0usize);
    for hb in batches {
        let hb = hb?;
        let (batch, targets) = to_device(&hb, device);
        let out = model.forward(&batch, t, false, None)?;
        let e = crate::eval::position_errors(&out.boxes, &targets.boxes, &hb.valid);
        sum += e.iter().map(|s| s.iter().sum::<f64>()).sum::<f64>();
        steps += hb.batch * t;
        samples += hb.batch;
        if let Some(score) = out.score {
            let p = score
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .unwrap_or_default();
            right += p
                .iter()
                .zip(&hb.labels)
                .filter(|(p, l)| (**p > 0.5) == (**l > 0.5))
                .count();
        }
    }
    let acc = model
        .cfg
        .has_classifier()
        .then(|| right as f64 / samples.max(1) as f64);
    Ok((sum / steps.max(1) as f64 * 1e3, acc))
}

/// Where a PHYRE run keeps its generated samples.
pub fn phyre_cache(out: &std::path::Path, g: &GenSettings) -> PathBuf {
    let dir = out
        .parent()
        .unwrap_or(std::path::Path::new("."))
        .join("data");
    dir.join(g.file_name())
}

enum Data {
    Simb {
        train: Arc<SimbSet>,
        windows: Arc<Vec<Window>>,
        /// The windows with a ball that touches no other (for `partner_drop`), and those balls.
        droppable: Arc<Vec<(Window, Vec<usize>)>>,
        val: SimbSet,
    },
    Phyre {
        train: Arc<PhyreSet>,
        val: PhyreSet,
    },
}

impl Data {
    fn load(s: &RunSettings, out: &std::path::Path) -> Result<Self, String> {
        let cfg = &s.model;
        let (k, t) = (cfg.input_size, cfg.pred_size_train);
        if !cfg.is_phyre() {
            let sim_cfg = SimbConfig::with_balls(cfg.max_num_objs);
            let train = SimbSet::generate(&sim_cfg, s.train_videos, TRAIN_SEED)
                .map_err(|e| e.to_string())?;
            let val =
                SimbSet::generate(&sim_cfg, s.val_videos, VAL_SEED).map_err(|e| e.to_string())?;
            let windows = train.windows(k, t);
            let droppable: Vec<(Window, Vec<usize>)> = if s.partner_drop > 0.0 {
                windows
                    .iter()
                    .map(|&(v, f)| {
                        let iso =
                            isolated_balls(&train.cfg, &train.videos[v], f, k + t, DROP_MARGIN);
                        ((v, f), iso)
                    })
                    .filter(|(_, iso)| !iso.is_empty())
                    .collect()
            } else {
                Vec::new()
            };
            if s.partner_drop > 0.0 && droppable.is_empty() {
                return Err(
                    "--partner-drop: no training window has a ball that touches no other".into(),
                );
            }
            return Ok(Data::Simb {
                train: Arc::new(train),
                windows: Arc::new(windows),
                droppable: Arc::new(droppable),
                val,
            });
        }
        if k != 1 {
            return Err("PHYRE samples have one input frame (input_size 1)".into());
        }
        let load = |split: &str, tasks: usize| -> Result<PhyreSet, String> {
            let mut g = GenSettings::new(&s.setup, split, t + 1);
            g.max_tasks = tasks;
            g.seed = s.seed;
            if split == "train" {
                g.set_samples_per_task(s.samples_per_task);
            }
            let path = phyre_cache(out, &g);
            if let Some(d) = path.parent() {
                std::fs::create_dir_all(d).map_err(|e| crate::io::err(d, e))?;
            }
            let bar = indicatif::ProgressBar::new(0);
            bar.set_style(
                indicatif::ProgressStyle::with_template(&format!(
                    "{{elapsed_precise}} simulating PHYRE {split} tasks [{{bar:30}}] {{pos}}/{{len}} eta {{eta}}"
                ))
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            let set = PhyreSet::load_or_generate(&path, &g, |done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })
            .map_err(|e| e.to_string())?;
            bar.finish_and_clear();
            eprintln!(
                "{}: {} samples, {:.0}% solved",
                path.display(),
                set.samples.len(),
                100.0 * set.solved_fraction()
            );
            if set.samples.is_empty() {
                return Err(format!("no PHYRE {split} samples were generated"));
            }
            Ok(set)
        };
        Ok(Data::Phyre {
            train: Arc::new(load("train", s.train_videos)?),
            val: load("dev", s.val_videos)?,
        })
    }

    /// Renders the batch of `step` (a pure function of the seed and the step).
    fn batch(&self, s: &RunSettings, step: u64) -> Result<HostBatch, String> {
        let cfg = &s.model;
        let (k, t, objects) = (cfg.input_size, cfg.pred_size_train, cfg.max_num_objs);
        match self {
            Data::Simb {
                train,
                windows,
                droppable,
                ..
            } => {
                let mut coin = step_rng(s.seed ^ DROP_STREAM, step);
                if s.partner_drop > 0.0 && coin.random_bool(s.partner_drop.min(1.0)) {
                    let (picked, f) = step_windows(s.seed, step, droppable, s.batch, true, true);
                    let w: Vec<Window> = picked.iter().map(|(w, _)| *w).collect();
                    let balls = train.cfg.radius.len();
                    let keep: Vec<Vec<usize>> = picked
                        .iter()
                        .map(|(_, iso)| {
                            let gone = iso[coin.random_range(0..iso.len())];
                            (0..balls).filter(|&b| b != gone).collect()
                        })
                        .collect();
                    return Ok(fill_batch_of(train, &w, &f, k, t, objects - 1, &keep));
                }
                let (w, f) = step_windows(s.seed, step, windows, s.batch, true, true);
                Ok(fill_batch(train, &w, &f, k, t, objects))
            }
            Data::Phyre { train, .. } => {
                let mut rng = step_rng(s.seed, step);
                let picked: Vec<&PhyreSample> = (0..s.batch)
                    .map(|_| &train.samples[rng.random_range(0..train.samples.len())])
                    .collect();
                phyre_batch(&picked, t, objects).map_err(|e| e.to_string())
            }
        }
    }

    /// One validation line and its JSON record.
    fn validate(&self, model: &Rpin, t: usize, device: &Device) -> (String, serde_json::Value) {
        match self {
            Data::Simb { val, .. } => {
                let v = validate(model, val, t, device);
                (
                    format!("validation error x1000 on [0,{t}] = {v:.3}"),
                    serde_json::json!({"error_x1000": v}),
                )
            }
            Data::Phyre { val, .. } => match validate_phyre(model, val, t, device) {
                Ok((v, acc)) => (
                    format!(
                        "validation error x1000 on [0,{t}] = {v:.3}{}",
                        acc.map(|a| format!(", success accuracy {a:.3}"))
                            .unwrap_or_default()
                    ),
                    serde_json::json!({"error_x1000": v, "success_accuracy": acc}),
                ),
                Err(e) => (
                    format!("validation failed: {e}"),
                    serde_json::json!({"error": e}),
                ),
            },
        }
    }
}

pub struct Trainer {
    pub settings: RunSettings,
    pub out: PathBuf,
    pub checkpoint_secs: f64,
    pub log_every: u64,
    pub eval_every: u64,
    pub progress: bool,
    /// Where the model trains: one device, or several for data parallelism (the first is the
    /// main one). Checkpoints hold host data, so a run resumes on any devices.
    pub devices: Vec<DeviceSpec>,
    /// Stop after this step (saving), as an interrupt would.
    pub stop_after: Option<u64>,
    /// Stop after this many seconds of this session's training (saving).
    pub max_secs: Option<f64>,
}

impl Trainer {
    pub fn run(&self, resume: bool, stop: Arc<AtomicBool>) -> Result<u64, String> {
        let s = &self.settings;
        let cfg = &s.model;
        let main_spec = *self.devices.first().ok_or("no device given")?;
        // Checked before anything is opened or written.
        if s.batch < self.devices.len() {
            return Err(format!(
                "a batch of {} cannot be split over {} devices",
                s.batch,
                self.devices.len()
            ));
        }
        let inner = crate::device::open(main_spec)?;
        let device = inner.clone().autodiff();
        let names: Vec<String> = self
            .devices
            .iter()
            .map(|d| crate::device::describe(*d, &inner))
            .collect();
        if self.devices.len() > 1 && self.devices.iter().all(|d| d.backend == Backend::Cpu) {
            eprintln!(
                "training on {} single-threaded CPU replicas sharing BatchNorm statistics",
                self.devices.len()
            );
        } else {
            eprintln!("training on {}", names.join(", "));
        }
        // CPU replicas get one thread each: they share the cores instead of each spreading
        // over all of them.
        let single = self.devices.len() > 1 && main_spec.backend == Backend::Cpu;
        let mut replicas = Vec::new();
        for spec in &self.devices[1..] {
            let dev = crate::device::open(*spec)?.autodiff();
            let m = Rpin::new(cfg, s.seed, &dev)?;
            replicas.push(parallel::Replica::new(m, dev, single)?);
        }
        let main_pool = if single {
            Some(parallel::single_thread_pool()?)
        } else {
            None
        };
        std::fs::create_dir_all(&self.out).map_err(|e| crate::io::err(&self.out, e))?;
        let mut model = Rpin::new(cfg, s.seed, &device)?;
        let mut adam = optim::Adam::new(cfg.solver.weight_decay as f32);
        let ckpt_path = self.out.join("checkpoint.safetensors");
        let mut step = 0u64;
        let mut elapsed_before = 0.0f64;
        let log_path = self.out.join("log.jsonl");
        if resume {
            let c = checkpoint::load_for_resume(&self.out, s, &mut model, &mut adam, &inner)?;
            step = c.step;
            elapsed_before = c.elapsed_secs;
            // Records past the checkpoint (logged before a kill) are logged again as the
            // resumed run redoes their steps.
            crate::io::LineLog::retain(&log_path, |l| {
                serde_json::from_str::<serde_json::Value>(l)
                    .ok()
                    .and_then(|v| v["step"].as_u64())
                    .is_some_and(|st| st <= step)
            })?;
            eprintln!("resuming {} at step {step}", ckpt_path.display());
        } else if let Some(init) = &s.init {
            checkpoint::load_init(init, &mut model)?;
            eprintln!("starting from the weights in {}", init.display());
        }
        parallel::broadcast(&mut model, &mut replicas);
        let data = Arc::new(Data::load(s, &self.out)?);
        let t = cfg.pred_size_train;

        // Batches are rendered on a second thread, one step ahead of the model.
        let (tx, rx) = mpsc::sync_channel::<(u64, Result<HostBatch, String>)>(2);
        {
            let (data, settings) = (data.clone(), s.clone());
            let stop = stop.clone();
            std::thread::spawn(move || {
                for st in step..settings.steps {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    if tx.send((st, data.batch(&settings, st))).is_err() {
                        break;
                    }
                }
            });
        }

        let mut log = crate::io::LineLog::open(&log_path)?;
        let bar = if self.progress {
            let b = indicatif::ProgressBar::new(s.steps);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:30}] {pos}/{len} {msg} eta {eta}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b.set_position(step);
            b
        } else {
            indicatif::ProgressBar::hidden()
        };
        let start = Instant::now();
        let mut last_ckpt = Instant::now();
        let mut window_t = Instant::now();
        let mut window_samples = 0usize;
        let mut sps = 0.0;
        let mut unlogged: Option<serde_json::Value> = None;
        let save = |model: &mut Rpin, adam: &optim::Adam, step: u64, secs: f64| {
            checkpoint::save(&ckpt_path, model, adam, s, step, secs)
        };
        while step < s.steps {
            if stop.load(Ordering::Relaxed)
                || self.stop_after.is_some_and(|n| step >= n)
                || self
                    .max_secs
                    .is_some_and(|m| start.elapsed().as_secs_f64() >= m)
            {
                break;
            }
            let Ok((st, hb)) = rx.recv() else {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                // The batch thread only ends early by panicking.
                return Err(format!(
                    "the batch thread stopped at step {step}; the last checkpoint is intact"
                ));
            };
            let hb = hb?;
            debug_assert_eq!(st, step);
            let iteration = step * s.batch as u64;
            let lr = optim::learning_rate(
                cfg.solver.base_lr,
                cfg.solver.warmup_iters,
                s.max_iters(),
                iteration,
            );
            let main = parallel::Main {
                model: &mut model,
                device: &device,
                pool: main_pool.as_ref(),
            };
            let (l, position) =
                parallel::step(main, &mut replicas, &mut adam, &hb, lr as f32, iteration, t)?;
            if !l.is_finite() {
                return Err(format!(
                    "loss became {l} at step {step}; stopping (the last checkpoint is intact)"
                ));
            }
            step += 1;
            window_samples += s.batch;
            let dt = window_t.elapsed().as_secs_f64();
            if dt > 5.0 {
                sps = window_samples as f64 / dt;
                window_t = Instant::now();
                window_samples = 0;
            }
            bar.set_position(step);
            bar.set_message(format!("loss {l:.5} lr {lr:.2e} {sps:.1} samples/s"));
            let secs = elapsed_before + start.elapsed().as_secs_f64();
            let rec = serde_json::json!({"kind": "train", "step": step, "samples": step * s.batch as u64,
                "loss": l, "position": position, "lr": lr, "samples_per_s": sps, "secs": secs});
            if step.is_multiple_of(self.log_every) || step == s.steps {
                log.line(&rec)?;
                unlogged = None;
            } else {
                // Logged when the run stops before the next logged step.
                unlogged = Some(rec);
            }
            if self.eval_every > 0 && (step.is_multiple_of(self.eval_every) || step == s.steps) {
                let (line, mut rec) = data.validate(&model, t, &device);
                rec["kind"] = "val".into();
                rec["step"] = step.into();
                rec["secs"] = secs.into();
                log.line(&rec)?;
                if self.progress {
                    bar.println(format!("step {step}: {line}"));
                } else {
                    eprintln!("step {step}: {line}");
                }
            }
            if last_ckpt.elapsed().as_secs_f64() > self.checkpoint_secs {
                save(&mut model, &adam, step, secs)?;
                last_ckpt = Instant::now();
            }
        }
        if let Some(rec) = unlogged {
            log.line(&rec)?;
        }
        let secs = elapsed_before + start.elapsed().as_secs_f64();
        save(&mut model, &adam, step, secs)?;
        bar.finish_and_clear();
        let mut meta = BTreeMap::new();
        meta.insert("steps".into(), step.to_string());
        meta.insert("samples".into(), (step * s.batch as u64).to_string());
        meta.insert("train_secs".into(), format!("{secs:.0}"));
        let bytes = crate::model::weights::save_bytes(&mut model, meta)?;
        crate::io::write_atomic(&self.out.join("model.safetensors"), &bytes)?;
        if let Err(e) = plot::plot_log(&log_path, &self.out.join("curves.png")) {
            eprintln!("plot skipped: {e}");
        }
        Ok(step)
    }
}
