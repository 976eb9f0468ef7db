//! Model configuration: every dimension of the official `Net`, with the three official presets.

use serde::{Deserialize, Serialize};

/// How objects interact inside the interaction network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Interaction {
    /// Convolutional Interaction Network (the paper's model): 3x3 convs on P x P states.
    Conv,
    /// Vector Interaction Network (the paper's ablation): fully connected layers on the
    /// flattened D*P*P state.
    Vector,
}

/// Hourglass backbone dimensions (`hourglass_bn`: 64/128, `hourglass_S_bn`: 16/32).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BackboneConfig {
    pub inplanes: usize,
    pub num_feats: usize,
    pub depth: usize,
    pub num_blocks: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RpinConfig {
    /// Preset name or a free label.
    pub name: String,
    pub image_channels: usize,
    pub input_height: usize,
    pub input_width: usize,
    pub backbone: BackboneConfig,
    pub ve_feat_dim: usize,
    pub in_feat_dim: usize,
    /// k: history frames fed to the model.
    pub input_size: usize,
    pub pred_size_train: usize,
    pub pred_size_test: usize,
    pub max_num_objs: usize,
    pub roi_pool_size: usize,
    pub roi_pool_spatial_scale: f32,
    pub roi_pool_sampling_ratio: i32,
    pub n_extra_roi_f: usize,
    pub n_extra_pred_f: usize,
    pub n_extra_selfd_f: usize,
    pub n_extra_reld_f: usize,
    pub n_extra_affector_f: usize,
    pub n_extra_aggregator_f: usize,
    pub extra_f_kernel: usize,
    pub extra_f_padding: usize,
    pub interaction: Interaction,
    /// 0 disables the mask head.
    pub mask_size: usize,
    /// Empty disables the success classifier.
    pub seq_picked_states: Vec<usize>,
    pub loss: LossConfig,
    pub solver: SolverConfig,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossConfig {
    pub position_loss_weight: f32,
    pub mask_loss_weight: f32,
    pub seq_cls_loss_weight: f32,
    pub discount_tau: f64,
}

/// Official solver settings. Iteration counts are in samples, as in the official trainer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolverConfig {
    pub base_lr: f64,
    pub weight_decay: f64,
    pub warmup_iters: u64,
    pub max_iters: u64,
    pub batch_size: usize,
}

impl RpinConfig {
    /// `configs/simb/rpcin.yaml`.
    pub fn simb() -> Self {
        RpinConfig {
            name: "simb".into(),
            image_channels: 3,
            input_height: 64,
            input_width: 64,
            backbone: BackboneConfig {
                inplanes: 16,
                num_feats: 32,
                depth: 3,
                num_blocks: 1,
            },
            ve_feat_dim: 64,
            in_feat_dim: 64,
            input_size: 4,
            pred_size_train: 20,
            pred_size_test: 40,
            max_num_objs: 3,
            roi_pool_size: 3,
            roi_pool_spatial_scale: 0.25,
            roi_pool_sampling_ratio: 1,
            n_extra_roi_f: 2,
            n_extra_pred_f: 0,
            n_extra_selfd_f: 0,
            n_extra_reld_f: 0,
            n_extra_affector_f: 0,
            n_extra_aggregator_f: 0,
            extra_f_kernel: 3,
            extra_f_padding: 1,
            interaction: Interaction::Conv,
            mask_size: 0,
            seq_picked_states: vec![],
            loss: LossConfig {
                position_loss_weight: 1.0,
                mask_loss_weight: 0.0,
                seq_cls_loss_weight: 0.0,
                discount_tau: 0.01,
            },
            solver: SolverConfig {
                base_lr: 1e-3,
                weight_decay: 1e-6,
                warmup_iters: 40_000,
                max_iters: 20_000_000,
                batch_size: 200,
            },
        }
    }

    /// `configs/phyre/rpcin_within_pred.yaml`.
    pub fn phyre() -> Self {
        RpinConfig {
            name: "phyre".into(),
            image_channels: 3,
            input_height: 128,
            input_width: 128,
            backbone: BackboneConfig {
                inplanes: 64,
                num_feats: 128,
                depth: 3,
                num_blocks: 1,
            },
            ve_feat_dim: 256,
            in_feat_dim: 256,
            input_size: 1,
            pred_size_train: 5,
            pred_size_test: 10,
            max_num_objs: 6,
            roi_pool_size: 5,
            roi_pool_spatial_scale: 0.25,
            roi_pool_sampling_ratio: 2,
            mask_size: 21,
            loss: LossConfig {
                position_loss_weight: 1.0,
                mask_loss_weight: 0.003,
                seq_cls_loss_weight: 0.0,
                discount_tau: 0.01,
            },
            solver: SolverConfig {
                base_lr: 2e-4,
                weight_decay: 3e-7,
                warmup_iters: 40_000,
                max_iters: 6_000_000,
                batch_size: 40,
            },
            ..Self::simb()
        }
    }

    /// `configs/phyre/rpcin_within_plan.yaml`: the prediction model plus the success classifier.
    pub fn phyre_plan() -> Self {
        let mut c = Self::phyre();
        c.name = "phyre-plan".into();
        c.pred_size_train = 10;
        c.seq_picked_states = vec![0, 3, 6, 9];
        c.loss.seq_cls_loss_weight = 0.02;
        c
    }

    pub fn preset(name: &str) -> Result<Self, String> {
        match name {
            "simb" => Ok(Self::simb()),
            "phyre" => Ok(Self::phyre()),
            "phyre-plan" => Ok(Self::phyre_plan()),
            "simb-small" => Ok(Self::simb_small()),
            "phyre-small" => Ok(Self::phyre_small()),
            other => Err(format!(
                "unknown config '{other}' (expected simb, phyre, phyre-plan, simb-small or phyre-small)"
            )),
        }
    }

    /// A narrower SimB model for fast live prediction in the page.
    pub fn simb_small() -> Self {
        let mut c = Self::simb();
        c.name = "simb-small".into();
        c.ve_feat_dim = 32;
        c.in_feat_dim = 32;
        c
    }

    /// A PHYRE model with the small backbone and the success classifier, trainable on CPUs.
    pub fn phyre_small() -> Self {
        let mut c = Self::phyre_plan();
        c.name = "phyre-small".into();
        c.backbone = BackboneConfig {
            inplanes: 16,
            num_feats: 32,
            depth: 3,
            num_blocks: 1,
        };
        c.ve_feat_dim = 64;
        c.in_feat_dim = 64;
        c
    }

    /// A PHYRE model (one input frame of a PHYRE scene), as opposed to SimB.
    pub fn is_phyre(&self) -> bool {
        self.name.starts_with("phyre")
    }

    pub fn has_mask(&self) -> bool {
        self.mask_size > 0
    }

    pub fn has_classifier(&self) -> bool {
        !self.seq_picked_states.is_empty()
    }

    /// Fewest rollout steps the classifier needs (it reads the state buffer at the picked indices).
    pub fn min_rollouts_for_classifier(&self) -> usize {
        self.seq_picked_states
            .iter()
            .map(|&p| (p + 1).saturating_sub(self.input_size))
            .max()
            .unwrap_or(0)
    }

    pub fn validate(&self) -> Result<(), String> {
        let nz = [
            ("image_channels", self.image_channels),
            ("input_height", self.input_height),
            ("input_width", self.input_width),
            ("ve_feat_dim", self.ve_feat_dim),
            ("in_feat_dim", self.in_feat_dim),
            ("input_size", self.input_size),
            ("max_num_objs", self.max_num_objs),
            ("roi_pool_size", self.roi_pool_size),
            ("backbone.inplanes", self.backbone.inplanes),
            ("backbone.num_feats", self.backbone.num_feats),
            ("backbone.depth", self.backbone.depth),
            ("backbone.num_blocks", self.backbone.num_blocks),
        ];
        for (n, v) in nz {
            if v == 0 {
                return Err(format!("config field {n} must be positive"));
            }
        }
        if self.max_num_objs < 2 {
            return Err("max_num_objs must be at least 2 (objects interact in pairs)".into());
        }
        if !(self.roi_pool_spatial_scale.is_finite() && self.roi_pool_spatial_scale > 0.0) {
            return Err("roi_pool_spatial_scale must be a positive number".into());
        }
        let extra = self.n_extra_roi_f
            + self.n_extra_pred_f
            + self.n_extra_selfd_f
            + self.n_extra_reld_f
            + self.n_extra_affector_f
            + self.n_extra_aggregator_f;
        // States keep their P x P size through every layer.
        if extra > 0 && self.extra_f_kernel != 2 * self.extra_f_padding + 1 {
            return Err(format!(
                "extra layers must keep the state size: extra_f_kernel {} needs extra_f_padding {}",
                self.extra_f_kernel,
                self.extra_f_kernel.saturating_sub(1) / 2
            ));
        }
        Ok(())
    }

    /// Builds a config from a parity fixture's `config.json` (the official code's settings).
    pub fn from_fixture_json(v: &serde_json::Value) -> Result<Self, String> {
        let get = |k: &str| v.get(k).ok_or_else(|| format!("config.json lacks '{k}'"));
        let uint = |k: &str| -> Result<usize, String> {
            get(k)?
                .as_u64()
                .map(|x| x as usize)
                .ok_or_else(|| format!("config.json '{k}' is not an unsigned integer"))
        };
        let float = |k: &str| -> Result<f64, String> {
            get(k)?
                .as_f64()
                .ok_or_else(|| format!("config.json '{k}' is not a number"))
        };
        let backbone_name = get("backbone")?.as_str().unwrap_or_default().to_string();
        let planes = get("backbone_inplanes/num_feats")?
            .as_array()
            .cloned()
            .unwrap_or_default();
        let hg = get("backbone_hourglass(depth,num_stacks,num_blocks)")?
            .as_array()
            .cloned()
            .unwrap_or_default();
        let idx = |a: &Vec<serde_json::Value>, i: usize, what: &str| -> Result<usize, String> {
            a.get(i)
                .and_then(|x| x.as_u64())
                .map(|x| x as usize)
                .ok_or_else(|| format!("config.json '{what}' is malformed"))
        };
        if !backbone_name.ends_with("_bn") {
            return Err(format!(
                "backbone '{backbone_name}' is not supported (only the BatchNorm hourglasses)"
            ));
        }
        if idx(&hg, 1, "backbone_hourglass")? != 1 {
            return Err("only one hourglass stack is supported".into());
        }
        if get("roi_pool_aligned").ok().and_then(|x| x.as_bool()) == Some(true)
            || get("roi_align_aligned").ok().and_then(|x| x.as_bool()) == Some(true)
        {
            return Err("RoIAlign with aligned=True is not what the official model uses".into());
        }
        let mask = get("mask_head")?.as_bool().unwrap_or(false);
        let cls = get("success_classifier")?.as_bool().unwrap_or(false);
        let picked = if cls {
            get("seq_picked_state_list")?
                .as_array()
                .ok_or("config.json 'seq_picked_state_list' is not a list")?
                .iter()
                .map(|x| x.as_u64().map(|x| x as usize).ok_or("bad picked state"))
                .collect::<Result<Vec<_>, _>>()?
        } else {
            vec![]
        };
        let solver = get("solver")?;
        let s = |k: &str| solver.get(k).and_then(|x| x.as_f64());
        let c = RpinConfig {
            name: get("fixture")
                .ok()
                .and_then(|x| x.as_str())
                .unwrap_or("fixture")
                .to_string(),
            image_channels: uint("image_channels")?,
            input_height: uint("input_height")?,
            input_width: uint("input_width")?,
            backbone: BackboneConfig {
                inplanes: idx(&planes, 0, "backbone_inplanes/num_feats")?,
                num_feats: idx(&planes, 1, "backbone_inplanes/num_feats")?,
                depth: idx(&hg, 0, "backbone_hourglass")?,
                num_blocks: idx(&hg, 2, "backbone_hourglass")?,
            },
            ve_feat_dim: uint("ve_feat_dim")?,
            in_feat_dim: uint("in_feat_dim")?,
            input_size: uint("n_history(INPUT_SIZE)")?,
            pred_size_train: uint("pred_size_train")?,
            pred_size_test: uint("pred_size_test")?,
            max_num_objs: uint("max_num_objs")?,
            roi_pool_size: uint("roi_pool_size")?,
            roi_pool_spatial_scale: float("roi_pool_spatial_scale")? as f32,
            roi_pool_sampling_ratio: get("roi_pool_sampling_ratio")?
                .as_i64()
                .ok_or("bad roi_pool_sampling_ratio")? as i32,
            n_extra_roi_f: uint("n_extra_roi_f")?,
            n_extra_pred_f: uint("n_extra_pred_f")?,
            n_extra_selfd_f: uint("n_extra_selfd_f")?,
            n_extra_reld_f: uint("n_extra_reld_f")?,
            n_extra_affector_f: uint("n_extra_affector_f")?,
            n_extra_aggregator_f: uint("n_extra_aggregator_f")?,
            extra_f_kernel: uint("extra_f_kernel")?,
            extra_f_padding: uint("extra_f_padding")?,
            interaction: Interaction::Conv,
            mask_size: if mask { uint("mask_size")? } else { 0 },
            seq_picked_states: picked,
            loss: LossConfig {
                position_loss_weight: float("position_loss_weight")? as f32,
                mask_loss_weight: float("mask_loss_weight")? as f32,
                seq_cls_loss_weight: float("seq_cls_loss_weight")? as f32,
                discount_tau: float("discount_tau")?,
            },
            solver: SolverConfig {
                base_lr: s("BASE_LR").unwrap_or(1e-3),
                weight_decay: s("WEIGHT_DECAY").unwrap_or(0.0),
                warmup_iters: s("WARMUP_ITERS").unwrap_or(0.0).max(0.0) as u64,
                max_iters: s("MAX_ITERS").ok_or("solver lacks MAX_ITERS")? as u64,
                batch_size: s("BATCH_SIZE").unwrap_or(1.0) as usize,
            },
        };
        c.validate()?;
        Ok(c)
    }
}
