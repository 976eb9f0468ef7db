//! What `train` may change from a configuration's official settings, merged in one place.

use std::path::PathBuf;

use crate::cli::{non_negative, non_negative_f32, positive, u64_in, usize_in, Config, Setup};

use super::RunSettings;

/// The run's settings as `train` takes them; unset options keep the official values.
#[derive(Clone, Debug, clap::Args)]
pub struct RunArgs {
    #[arg(long, value_enum, default_value = "simb")]
    pub config: Config,
    /// Optimiser steps, 1 to 10^8. The schedule (warmup, cosine decay, discount tau) spans them
    /// unless --max-iters is given.
    #[arg(long, default_value_t = 100_000, value_parser = u64_in::<1, 100_000_000>)]
    pub steps: u64,
    /// Batch size, 1 to 1024 (official: 200 for SimB, 40 for PHYRE).
    #[arg(long, value_parser = usize_in::<1, 1024>)]
    pub batch: Option<usize>,
    /// Base learning rate, in (0, 1] (official: 1e-3 SimB, 2e-4 PHYRE).
    #[arg(long, value_parser = positive::<1>)]
    pub lr: Option<f64>,
    /// L2 weight decay, in [0, 1].
    #[arg(long, value_parser = non_negative::<1>)]
    pub weight_decay: Option<f64>,
    /// Warmup length in samples (official 40,000).
    #[arg(long, value_parser = u64_in::<0, 1_000_000_000_000>)]
    pub warmup: Option<u64>,
    /// Schedule length in samples (default: steps x batch).
    #[arg(long, value_parser = u64_in::<1, 1_000_000_000_000>)]
    pub max_iters: Option<u64>,
    /// Weight of the success classifier's loss, in [0, 1000] (official 0.02 for phyre-plan).
    #[arg(long, value_parser = non_negative_f32::<1000>)]
    pub seq_cls_loss_weight: Option<f32>,
    /// Weight of the mask loss, in [0, 1000] (official 0.003 for PHYRE).
    #[arg(long, value_parser = non_negative_f32::<1000>)]
    pub mask_loss_weight: Option<f32>,
    /// Final-step weight of the discounted position loss at the schedule's start, in (0, 1]
    /// (official 0.01); 1 weights every step equally from the start, as at the end of a full
    /// schedule.
    #[arg(long, value_parser = positive::<1>)]
    pub discount_tau: Option<f64>,
    /// Rollout length in training, 1 to 100 (official 20 SimB, 5 PHYRE).
    #[arg(long, value_parser = usize_in::<1, 100>)]
    pub pred_size_train: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// SimB: training videos (up to 100000; default 1000). PHYRE: fold-0 train tasks used
    /// (0, the default: all 1600).
    #[arg(long, value_parser = usize_in::<0, 100_000>)]
    pub train_videos: Option<usize>,
    /// SimB: validation videos (up to 100000; default 100). PHYRE: fold-0 dev tasks used
    /// (default 16; 0: all 400).
    #[arg(long, value_parser = usize_in::<0, 100_000>)]
    pub val_videos: Option<usize>,
    /// PHYRE evaluation setup: ball_within_template (PHYRE-W) or ball_cross_template (PHYRE-C).
    #[arg(long, value_enum, default_value = "ball_within_template")]
    pub setup: Setup,
    /// Start from these weights (rpin or official, .safetensors or .pth) instead of random
    /// ones.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// PHYRE: at most this many solved training samples per task, with as many unsolved ones,
    /// among its first 25x as many valid candidate actions; 1 to 256 (default 4).
    #[arg(long, value_parser = usize_in::<1, 256>)]
    pub samples_per_task: Option<usize>,
    /// SimB: the share of batches, in [0, 1], that leave out of the objects one ball touching
    /// no other in the window (default 0, as the official code). It teaches that a distant
    /// partner adds nothing, so that a model trained on 3 balls carries over to 5.
    #[arg(long, value_parser = non_negative::<1>)]
    pub partner_drop: Option<f64>,
}

fn set<T>(dst: &mut T, v: Option<T>) {
    if let Some(v) = v {
        *dst = v;
    }
}

impl RunArgs {
    /// The configuration's official settings with these changes.
    pub fn settings(&self) -> Result<RunSettings, String> {
        let mut model = self.config.preset();
        let (s, l) = (&mut model.solver, &mut model.loss);
        set(&mut s.batch_size, self.batch);
        set(&mut s.base_lr, self.lr);
        set(&mut s.weight_decay, self.weight_decay);
        set(&mut s.warmup_iters, self.warmup);
        set(&mut l.seq_cls_loss_weight, self.seq_cls_loss_weight);
        set(&mut l.mask_loss_weight, self.mask_loss_weight);
        set(&mut l.discount_tau, self.discount_tau);
        set(&mut model.pred_size_train, self.pred_size_train);
        let batch = model.solver.batch_size;
        model.solver.max_iters = self.max_iters.unwrap_or(self.steps * batch as u64);
        let phyre = model.is_phyre();
        let settings = RunSettings {
            steps: self.steps,
            batch,
            seed: self.seed,
            train_videos: self.train_videos.unwrap_or(if phyre { 0 } else { 1000 }),
            val_videos: self.val_videos.unwrap_or(if phyre { 16 } else { 100 }),
            setup: if phyre {
                self.setup.name().into()
            } else {
                String::new()
            },
            init: self.init.clone(),
            samples_per_task: self
                .samples_per_task
                .unwrap_or(crate::data::phyre::DEFAULT_SOLVED_PER_TASK),
            partner_drop: self.partner_drop.unwrap_or(0.0),
            model,
        };
        if !phyre && self.samples_per_task.is_some() {
            return Err("--samples-per-task is for PHYRE configs".into());
        }
        if phyre && self.partner_drop.is_some() {
            return Err("--partner-drop is for SimB configs".into());
        }
        if !phyre && (settings.train_videos == 0 || settings.val_videos == 0) {
            return Err("--train-videos and --val-videos must be positive for SimB".into());
        }
        Ok(settings)
    }
}
