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

    /// Why this model cannot read SimB tables of `width` x `height` RGB pixels, if it cannot.
    pub fn check_simb_input(&self, width: usize, height: usize) -> Result<(), String> {
        if self.is_phyre()
            || self.image_channels != 3
            || self.input_width != width
            || self.input_height != height
        {
            return Err(format!(
                "the model ('{}', {}x{}x{} images) is not a SimB model for a {width}x{height}x3 table",
                self.name, self.input_width, self.input_height, self.image_channels
            ));
        }
        Ok(())
    }

    /// Why this model cannot read PHYRE scenes (`size` x `size` RGB, one frame), if it cannot.
    pub fn check_phyre_input(&self, size: usize) -> Result<(), String> {
        if !self.is_phyre()
            || self.image_channels != 3
            || self.input_width != size
            || self.input_height != size
            || self.input_size != 1
        {
            return Err(format!(
                "the model ('{}') is not a PHYRE model ({size}x{size} input, one history frame)",
                self.name
            ));
        }
        Ok(())
    }

    pub fn has_mask(&self) -> bool {
        self.mask_size > 0
    }

    pub fn has_classifier(&self) -> bool {
        !self.seq_picked_states.is_empty()
    }

    /// An error naming the model unless it has a success classifier.
    pub fn check_classifier(&self) -> Result<(), String> {
        match self.has_classifier() {
            true => Ok(()),
            false => Err(format!(
                "the '{}' model has no success classifier",
                self.name
            )),
        }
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
        let f = OfficialConfig::deserialize(v).map_err(|e| format!("config.json: {e}"))?;
        if !f.backbone.ends_with("_bn") {
            return Err(format!(
                "backbone '{}' is not supported (only the BatchNorm hourglasses)",
                f.backbone
            ));
        }
        let [depth, stacks, num_blocks] = f.hourglass;
        if stacks != 1 {
            return Err("only one hourglass stack is supported".into());
        }
        if f.roi_pool_aligned || f.roi_align_aligned {
            return Err("RoIAlign with aligned=True is not what the official model uses".into());
        }
        let s = &f.solver;
        let c = RpinConfig {
            name: f.fixture.unwrap_or_else(|| "fixture".into()),
            image_channels: f.image_channels,
            input_height: f.input_height,
            input_width: f.input_width,
            backbone: BackboneConfig {
                inplanes: f.planes[0],
                num_feats: f.planes[1],
                depth,
                num_blocks,
            },
            ve_feat_dim: f.ve_feat_dim,
            in_feat_dim: f.in_feat_dim,
            input_size: f.input_size,
            pred_size_train: f.pred_size_train,
            pred_size_test: f.pred_size_test,
            max_num_objs: f.max_num_objs,
            roi_pool_size: f.roi_pool_size,
            roi_pool_spatial_scale: f.roi_pool_spatial_scale,
            roi_pool_sampling_ratio: f.roi_pool_sampling_ratio,
            n_extra_roi_f: f.n_extra_roi_f,
            n_extra_pred_f: f.n_extra_pred_f,
            n_extra_selfd_f: f.n_extra_selfd_f,
            n_extra_reld_f: f.n_extra_reld_f,
            n_extra_affector_f: f.n_extra_affector_f,
            n_extra_aggregator_f: f.n_extra_aggregator_f,
            extra_f_kernel: f.extra_f_kernel,
            extra_f_padding: f.extra_f_padding,
            interaction: Interaction::Conv,
            mask_size: if f.mask_head { f.mask_size } else { 0 },
            seq_picked_states: match (f.success_classifier, f.seq_picked_state_list) {
                (false, _) => vec![],
                (true, Some(p)) => p,
                (true, None) => return Err("config.json lacks 'seq_picked_state_list'".into()),
            },
            loss: LossConfig {
                position_loss_weight: f.position_loss_weight,
                mask_loss_weight: f.mask_loss_weight,
                seq_cls_loss_weight: f.seq_cls_loss_weight,
                discount_tau: f.discount_tau,
            },
            solver: SolverConfig {
                base_lr: s.base_lr.unwrap_or(1e-3),
                weight_decay: s.weight_decay.unwrap_or(0.0),
                warmup_iters: s.warmup_iters.unwrap_or(0.0).max(0.0) as u64,
                max_iters: s.max_iters as u64,
                batch_size: s.batch_size.unwrap_or(1.0) as usize,
            },
        };
        c.validate()?;
        Ok(c)
    }
}

/// The official model settings as the parity fixtures' `config.json` records them.
#[derive(Deserialize)]
struct OfficialConfig {
    fixture: Option<String>,
    image_channels: usize,
    input_height: usize,
    input_width: usize,
    backbone: String,
    #[serde(rename = "backbone_inplanes/num_feats")]
    planes: [usize; 2],
    #[serde(rename = "backbone_hourglass(depth,num_stacks,num_blocks)")]
    hourglass: [usize; 3],
    ve_feat_dim: usize,
    in_feat_dim: usize,
    #[serde(rename = "n_history(INPUT_SIZE)")]
    input_size: usize,
    pred_size_train: usize,
    pred_size_test: usize,
    max_num_objs: usize,
    roi_pool_size: usize,
    roi_pool_spatial_scale: f32,
    roi_pool_sampling_ratio: i32,
    #[serde(default)]
    roi_pool_aligned: bool,
    #[serde(default)]
    roi_align_aligned: bool,
    n_extra_roi_f: usize,
    n_extra_pred_f: usize,
    n_extra_selfd_f: usize,
    n_extra_reld_f: usize,
    n_extra_affector_f: usize,
    n_extra_aggregator_f: usize,
    extra_f_kernel: usize,
    extra_f_padding: usize,
    mask_head: bool,
    mask_size: usize,
    success_classifier: bool,
    seq_picked_state_list: Option<Vec<usize>>,
    position_loss_weight: f32,
    mask_loss_weight: f32,
    seq_cls_loss_weight: f32,
    discount_tau: f64,
    solver: OfficialSolver,
}

#[derive(Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
struct OfficialSolver {
    base_lr: Option<f64>,
    weight_decay: Option<f64>,
    warmup_iters: Option<f64>,
    max_iters: f64,
    batch_size: Option<f64>,
}
