//! `Net` of `rpin/models/rpcin.py`: backbone, RoIAlign, roi2state, one interaction network per
//! history slot, predictor, and the box / mask / success heads. The rollout stays in feature
//! space.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor, TensorData};

use super::backbone::Hourglass;
use super::config::{Interaction, RpinConfig};
use super::host::{relayout, row_tensor, values, HostConv, HostLayer};
use super::interaction::{HostNet, InterNet, Pairs, PreparedNet};
use super::kinks::relu;
use super::layers::{
    chain, from_columns, join, to_columns, Conv, ConvRelu, FlatLayer, Form, Init, Kernel, Lin,
    Visitor,
};
use super::roi_align::{roi_align, Roi};

pub struct Rpin {
    pub cfg: RpinConfig,
    backbone: Hourglass,
    roi2state: ConvRelu,
    graph: Vec<InterNet>,
    predictor: ConvRelu,
    bbox_decoder: Lin,
    mask_decoder: Option<(Lin, Lin)>,
    seq_feature: Option<(Lin, Lin)>,
    seq_score: Option<Lin>,
    /// Inference only: roi2state and the interaction networks on flattened states, one per form
    /// (encoding alone and whole predictions may ask for different ones), built on first use
    /// and dropped whenever weights are visited. Training rebuilds them every forward pass so
    /// that gradients reach the kernels.
    prepared: Mutex<Vec<Prepared>>,
}

/// Fewest state rows (batch x objects) for which unrolled convs beat the im2col convs
/// (`Kernel::Patches`). SimB training on one thread, samples/s unrolled against im2col, two
/// rounds: 96 rows 13.81 / 16.30, 13.50 / 16.03; 192 rows 15.78 / 18.33, 15.09 / 15.58; 300
/// rows 18.15 / 15.89, 16.37 / 15.09.
const UNROLL_ROWS: usize = 256;

/// Most state rows for which inference holds the rollout's states as columns (`Form::Columns`).
/// SimB at batch 1 (3 rows) in the browser on two threads, best rollout step of three runs in
/// interleaved page loads: 1.40-1.44 ms as rows, 1.26-1.30 as columns; natively 0.62-0.66
/// against 0.46-0.49 (with the row gather).
const COLUMN_ROWS: usize = 8;

#[derive(Clone)]
struct Prepared {
    /// The form of `graph` and `predictor`; `roi2state` runs on rows.
    form: Form,
    roi2state: Vec<FlatLayer>,
    graph: Vec<PreparedNet>,
    predictor: Predictor,
    /// The rollout on host memory, where asked for (see `host_rollout`).
    host: Option<Arc<HostRollout>>,
}

/// Whether inference on a few states rolls out on host memory (`super::host`): in the browser
/// on the CPU backend. Batch-1 SimB step in Node 1.1 ms against 2.0 on the backend's ops;
/// natively the backend (its gemm on AVX-512) took 0.39-0.45 ms against 2.0-2.2 for this code.
fn host_rollout(device: &Device) -> bool {
    #[cfg(all(target_arch = "wasm32", feature = "web"))]
    {
        *device == Device::flex()
    }
    #[cfg(not(all(target_arch = "wasm32", feature = "web")))]
    {
        let _ = device;
        false
    }
}

/// The history slots' networks and the predictor on host memory, states channels-last.
struct HostRollout {
    graph: Vec<HostNet>,
    /// The predictor's first layer, one part per slot (as `Predictor::Parts`).
    parts: Vec<HostConv>,
    bias: Vec<f32>,
    rest: Vec<HostLayer>,
    d: usize,
    p: usize,
}

impl HostRollout {
    fn new(graph: &[InterNet], predictor: &[Conv], p: usize) -> Option<Self> {
        let first = &predictor[0];
        let [_, cin, _, _] = first.weight.dims();
        let d = cin / graph.len();
        Some(HostRollout {
            graph: graph.iter().map(|g| g.host(p)).collect::<Option<_>>()?,
            parts: slot_kernels(first, graph.len())
                .iter()
                .map(|w| HostConv::new(w, first.padding))
                .collect::<Option<_>>()?,
            bias: values(&first.bias),
            rest: predictor[1..]
                .iter()
                .map(|c| HostLayer::new(&c.weight, &c.bias, c.padding))
                .collect::<Option<_>>()?,
            d,
            p,
        })
    }

    /// Slot `j`'s contribution to the next state from its state `x`.
    fn part(&self, j: usize, x: &[f32], objects: usize, valid: &[f32]) -> Vec<f32> {
        self.parts[j].apply(&self.graph[j].forward(x, objects, valid), self.p)
    }

    fn state(&self, parts: Vec<Vec<f32>>) -> Vec<f32> {
        let mut parts = parts.into_iter();
        let mut sum = parts.next().expect("a slot");
        for part in parts {
            super::host::add_into(&mut sum, &part);
        }
        super::host::add_relu(&mut sum, &self.bias);
        super::host::chain(&self.rest, sum, self.p)
    }

    /// `num_rollouts` states from the history slots (rows `[B*O, F]`), as rows.
    fn rollout(
        &self,
        slots: &[Tensor<2>],
        steps: usize,
        objects: usize,
        valid: &[f32],
        lanes: usize,
    ) -> Vec<Tensor<2>> {
        let pp = self.p * self.p;
        let device = slots[0].device();
        let slots: Vec<Vec<f32>> = slots
            .iter()
            .map(|s| relayout(&values(s), self.d, pp, false))
            .collect();
        let part = |j: usize, x: &Vec<f32>| self.part(j, x, objects, valid);
        let next = |parts: Vec<Vec<f32>>| self.state(parts);
        let states = if lanes > 1 {
            rollout_in_lanes(slots, steps, lanes, part, next)
        } else {
            let mut slots = slots;
            let mut states = Vec::with_capacity(steps);
            for _ in 0..steps {
                let work: Vec<(usize, &Vec<f32>)> = slots.iter().enumerate().collect();
                let s = next(super::par_map(&work, |(j, x)| part(*j, x)));
                states.push(s.clone());
                slots.remove(0);
                slots.push(s);
            }
            states
        };
        states
            .iter()
            .map(|s| row_tensor(s, self.d, pp, &device))
            .collect()
    }
}

/// The predictor's first layer split by input channels into one kernel per history slot (its
/// input is the slots' outputs side by side).
fn slot_kernels(first: &Conv, slots: usize) -> Vec<Tensor<4>> {
    let [cout, cin, k, _] = first.weight.dims();
    let d = cin / slots;
    (0..slots)
        .map(|j| {
            first
                .weight
                .clone()
                .slice([0..cout, j * d..(j + 1) * d, 0..k, 0..k])
        })
        .collect()
}

/// The predictor on flattened states. Its first layer is a 1x1 conv over the history slots'
/// outputs side by side, so it is a sum of one part per slot: at inference each slot's thread
/// applies its own part, and what is left (the sum, the bias, ReLU) is small enough for every
/// lane to do, without waiting for one thread to do it.
#[derive(Clone)]
enum Predictor {
    /// One conv on the concatenated slot outputs (one wide matmul), for training, on rows: the
    /// channel concatenation of the slots is the concatenation of their flattened states.
    Whole(Vec<FlatLayer>),
    Parts {
        parts: Vec<Kernel>,
        bias: Box<Tensor<2>>,
        rest: Vec<FlatLayer>,
    },
}

impl Predictor {
    fn new(layers: &[Conv], slots: usize, p: usize, form: Form, whole: bool) -> Self {
        if whole {
            return Predictor::Whole(layers.iter().map(|c| c.flat(p, form)).collect());
        }
        let first = &layers[0];
        Predictor::Parts {
            parts: slot_kernels(first, slots)
                .iter()
                .map(|w| Kernel::conv(w, first.padding, p, form))
                .collect(),
            bias: Box::new(form.bias(first.form_bias(p, form))),
            rest: layers[1..].iter().map(|c| c.flat(p, form)).collect(),
        }
    }

    /// What slot `j`'s output `c` contributes (`c` itself for the whole conv).
    fn part(&self, j: usize, c: Tensor<2>) -> Tensor<2> {
        match self {
            Predictor::Whole(_) => c,
            Predictor::Parts { parts, .. } => parts[j].apply(c),
        }
    }

    /// The next state from every slot's `part`, in slot order.
    fn state(&self, parts: Vec<Tensor<2>>) -> Tensor<2> {
        match self {
            Predictor::Whole(layers) => chain(layers, Tensor::cat(parts, 1)),
            Predictor::Parts { bias, rest, .. } => {
                let sum = parts.into_iter().reduce(|a, b| a + b).expect("a slot");
                chain(rest, relu(sum + (**bias).clone()))
            }
        }
    }
}

/// One batch of model inputs.
pub struct Batch {
    /// `[B, N, C, H, W]`, RGB in [0, 1].
    pub images: Tensor<5>,
    /// `B*N*O` RoIs in (b, t, o) order; column 0 is the image index `b*N + t`.
    pub rois: Vec<Roi>,
    /// `B*O*O` pair validity, `pairs[b][i][j]` = valid_i * valid_j.
    pub pair_valid: Vec<f32>,
    /// `B*O` success-head weights (`g_idx[b, o*(O-1), 2]` officially).
    pub object_weight: Vec<f32>,
    pub batch: usize,
    pub objects: usize,
}

impl Batch {
    /// From pixel boxes `[B][N][O]` (x1, y1, x2, y2) and per-object validity `[B][O]`.
    pub fn new(images: Tensor<5>, boxes: &[f32], valid: &[f32], objects: usize) -> Self {
        let [b, n, _, _, _] = images.dims();
        let mut rois = Vec::with_capacity(b * n * objects);
        for bi in 0..b {
            for t in 0..n {
                for o in 0..objects {
                    let k = ((bi * n + t) * objects + o) * 4;
                    rois.push([
                        (bi * n + t) as f32,
                        boxes[k],
                        boxes[k + 1],
                        boxes[k + 2],
                        boxes[k + 3],
                    ]);
                }
            }
        }
        let mut pair_valid = vec![0f32; b * objects * objects];
        let mut object_weight = vec![0f32; b * objects];
        for bi in 0..b {
            let v = &valid[bi * objects..(bi + 1) * objects];
            for i in 0..objects {
                for j in 0..objects {
                    if i != j {
                        pair_valid[(bi * objects + i) * objects + j] = v[i] * v[j];
                    }
                }
                let first = if i == 0 { 1 } else { 0 };
                object_weight[bi * objects + i] = v[i] * v[first];
            }
        }
        Self::from_parts(images, rois, pair_valid, object_weight, objects)
    }

    /// From the official tensors: `rois` `(B, N, O, 5)` and `g_idx` `(B, O*(O-1), 3)`.
    pub fn from_official(
        images: Tensor<5>,
        rois: &[f32],
        g_idx: &[i64],
        objects: usize,
    ) -> Result<Self, String> {
        let [b, n, _, _, _] = images.dims();
        if rois.len() != b * n * objects * 5 {
            return Err(format!(
                "rois has {} values, expected B*N*O*5 = {}",
                rois.len(),
                b * n * objects * 5
            ));
        }
        let rows = objects * (objects - 1);
        if g_idx.len() != b * rows * 3 {
            return Err(format!(
                "g_idx has {} values, expected B*O*(O-1)*3 = {}",
                g_idx.len(),
                b * rows * 3
            ));
        }
        let rois = rois
            .chunks_exact(5)
            .map(|c| [c[0], c[1], c[2], c[3], c[4]])
            .collect();
        let mut pair_valid = vec![0f32; b * objects * objects];
        let mut object_weight = vec![0f32; b * objects];
        for bi in 0..b {
            for r in 0..rows {
                let g = &g_idx[(bi * rows + r) * 3..(bi * rows + r) * 3 + 3];
                let (i, j) = (g[0] as usize, g[1] as usize);
                // The official model sums each block of O-1 rows into receiver r / (O-1).
                if i != r / (objects - 1) || j >= objects || i == j {
                    return Err(format!(
                        "g_idx row {r} of sample {bi} is ({i}, {j}); the official pair order \
                         (i-major, j != i ascending) is required"
                    ));
                }
                pair_valid[(bi * objects + i) * objects + j] = g[2] as f32;
                if r % (objects - 1) == 0 {
                    object_weight[bi * objects + i] = g[2] as f32;
                }
            }
        }
        Ok(Self::from_parts(
            images,
            rois,
            pair_valid,
            object_weight,
            objects,
        ))
    }

    fn from_parts(
        images: Tensor<5>,
        rois: Vec<Roi>,
        pair_valid: Vec<f32>,
        object_weight: Vec<f32>,
        objects: usize,
    ) -> Self {
        let batch = images.dims()[0];
        Batch {
            images,
            rois,
            pair_valid,
            object_weight,
            batch,
            objects,
        }
    }
}

pub struct Outputs {
    /// `[B, T, O, 4]` normalised (xc, yc, w, h).
    pub boxes: Tensor<4>,
    /// `[B, T, O, M, M]` probabilities.
    pub masks: Option<Tensor<5>>,
    /// `[B]` success probability.
    pub score: Option<Tensor<1>>,
}

/// Intermediate tensors, named as in the parity fixtures.
#[derive(Default)]
pub struct Trace {
    pub tensors: Vec<(String, Tensor<4>)>,
    pub graph0: Option<Tensor<4>>,
}

impl std::fmt::Debug for Rpin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Rpin({})", self.cfg.name)
    }
}

impl Rpin {
    pub fn new(cfg: &RpinConfig, seed: u64, device: &Device) -> Result<Self, String> {
        cfg.validate()?;
        if cfg.n_extra_roi_f > 0 && cfg.ve_feat_dim != cfg.in_feat_dim {
            return Err(
                "extra roi2state layers need ve_feat_dim == in_feat_dim (as officially)".into(),
            );
        }
        let mut init = Init::new(seed);
        let d = cfg.in_feat_dim;
        let p = cfg.roi_pool_size;
        let f = d * p * p;
        let backbone = Hourglass::new(
            &cfg.backbone,
            cfg.image_channels,
            cfg.ve_feat_dim,
            &mut init,
            device,
        );
        let mut roi2state = vec![Conv::new(cfg.ve_feat_dim, d, 3, 1, 1, &mut init, device)];
        for _ in 0..cfg.n_extra_roi_f {
            roi2state.push(Conv::new(
                cfg.ve_feat_dim,
                d,
                cfg.extra_f_kernel,
                1,
                cfg.extra_f_padding,
                &mut init,
                device,
            ));
        }
        let graph = (0..cfg.input_size)
            .map(|_| InterNet::new(cfg, &mut init, device))
            .collect();
        let mut predictor = vec![Conv::new(d * cfg.input_size, d, 1, 1, 0, &mut init, device)];
        for _ in 0..cfg.n_extra_pred_f {
            predictor.push(Conv::new(
                d,
                d,
                cfg.extra_f_kernel,
                1,
                cfg.extra_f_padding,
                &mut init,
                device,
            ));
        }
        let bbox_decoder = Lin::new(f, 4, &mut init, device);
        let mask_decoder = cfg.has_mask().then(|| {
            (
                Lin::new(f, d, &mut init, device),
                Lin::new(d, cfg.mask_size * cfg.mask_size, &mut init, device),
            )
        });
        let (seq_feature, seq_score) = if cfg.has_classifier() {
            (
                Some((
                    Lin::new(f, 4 * d, &mut init, device),
                    Lin::new(4 * d, d, &mut init, device),
                )),
                Some(Lin::new(
                    d * cfg.seq_picked_states.len(),
                    1,
                    &mut init,
                    device,
                )),
            )
        } else {
            (None, None)
        };
        Ok(Rpin {
            cfg: cfg.clone(),
            backbone,
            roi2state: ConvRelu { layers: roi2state },
            graph,
            predictor: ConvRelu { layers: predictor },
            bbox_decoder,
            mask_decoder,
            seq_feature,
            seq_score,
            prepared: Mutex::new(Vec::new()),
        })
    }

    /// The layers on flattened states for a batch of `rows` states.
    fn prepared(&self, rows: usize, host: bool) -> Prepared {
        let autodiff = self.device().is_autodiff();
        let on_rows = if rows >= UNROLL_ROWS {
            Form::Unrolled
        } else {
            Form::Patches
        };
        let form = if rows <= COLUMN_ROWS && !autodiff && self.cfg.interaction == Interaction::Conv
        {
            Form::Columns
        } else {
            on_rows
        };
        let host = host && form == Form::Columns;
        let mut cache = self.prepared.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(p) = cache.iter_mut().find(|p| p.form == form) {
            if host && p.host.is_none() {
                p.host =
                    HostRollout::new(&self.graph, &self.predictor.layers, self.cfg.roi_pool_size)
                        .map(Arc::new);
            }
            let mut p = p.clone();
            if !host {
                p.host = None;
            }
            return p;
        }
        let p = self.cfg.roi_pool_size;
        let prepared = Prepared {
            form,
            roi2state: self.roi2state.flat(p, on_rows),
            graph: self.graph.iter().map(|g| g.prepare(p, form)).collect(),
            predictor: Predictor::new(
                &self.predictor.layers,
                self.cfg.input_size,
                p,
                form,
                autodiff,
            ),
            host: host
                .then(|| HostRollout::new(&self.graph, &self.predictor.layers, p))
                .flatten()
                .map(Arc::new),
        };
        if !autodiff {
            cache.push(prepared.clone());
        }
        prepared
    }

    /// Waits for queued work (backends may run asynchronously).
    pub fn sync(&self) {
        let _ = self.bbox_decoder.bias.to_data();
    }

    pub fn device(&self) -> Device {
        self.bbox_decoder.bias.device()
    }

    /// Visits every tensor under its official `state_dict` name.
    pub fn visit(&mut self, v: &mut dyn Visitor) {
        *self
            .prepared
            .get_mut()
            .unwrap_or_else(PoisonError::into_inner) = Vec::new();
        self.backbone.visit("backbone", v);
        self.roi2state.visit("roi2state", v);
        for (j, g) in self.graph.iter_mut().enumerate() {
            g.visit(&format!("graph.{j}"), v);
        }
        self.predictor.visit("predictor", v);
        self.bbox_decoder.visit("bbox_decoder", v);
        if let Some((a, b)) = &mut self.mask_decoder {
            a.visit("mask_decoder.0", v);
            b.visit("mask_decoder.2", v);
        }
        if let Some((a, b)) = &mut self.seq_feature {
            a.visit("seq_feature.0", v);
            b.visit("seq_feature.2", v);
        }
        if let Some(s) = &mut self.seq_score {
            s.visit(&join("seq_score", "0"), v);
        }
    }

    /// Backbone, RoIAlign and roi2state: `[B*N*O, D, P, P]` initial states in (b, t, o) order.
    pub fn encode(&self, batch: &Batch, train: bool, trace: Option<&mut Trace>) -> Tensor<4> {
        let rows = batch.rois.len();
        self.encode_with(&self.prepared(rows, false).roi2state, batch, train, trace)
    }

    fn encode_with(
        &self,
        roi2state: &[FlatLayer],
        batch: &Batch,
        train: bool,
        trace: Option<&mut Trace>,
    ) -> Tensor<4> {
        let [b, n, c, h, w] = batch.images.dims();
        let x = batch.images.clone().reshape([b * n, c, h, w]);
        // Inference runs the frames through the backbone in parallel parts (BatchNorm uses its
        // running statistics, so each frame's features do not depend on the others).
        let feats = if train || x.device().is_autodiff() || b * n < 2 {
            self.backbone.forward(x, train)
        } else {
            let (parts, backbone) = (x.chunk(2, 0), &self.backbone);
            Tensor::cat(
                super::par_map(&parts, |p| backbone.forward(p.clone(), false)),
                0,
            )
        };
        let pooled = roi_align(
            feats.clone(),
            &batch.rois,
            self.cfg.roi_pool_size,
            self.cfg.roi_pool_spatial_scale,
            self.cfg.roi_pool_sampling_ratio,
        );
        let [r, c, p, _] = pooled.dims();
        let state = chain(roi2state, pooled.clone().reshape([r, c * p * p]));
        let state = state.reshape([r, self.cfg.in_feat_dim, p, p]);
        if let Some(t) = trace {
            t.tensors.push(("backbone_out".into(), feats));
            t.tensors.push(("roi_align_out".into(), pooled));
            t.tensors.push(("init_state".into(), state.clone()));
        }
        state
    }

    fn pairs(&self, batch: &Batch, device: &Device) -> Pairs {
        let o = batch.objects;
        let valid = Tensor::from_data(
            TensorData::new(batch.pair_valid.clone(), [batch.batch, o, o, 1]),
            device,
        );
        let off: Vec<f32> = (0..o * o)
            .map(|k| if k / o == k % o { 0.0 } else { 1.0 })
            .collect();
        let offdiag = Tensor::from_data(TensorData::new(off, [1, o, o, 1]), device);
        Pairs { valid, offdiag }
    }

    /// The whole model: encode the k history frames, then roll out `num_rollouts` steps.
    pub fn forward(
        &self,
        batch: &Batch,
        num_rollouts: usize,
        train: bool,
        trace: Option<&mut Trace>,
    ) -> Result<Outputs, String> {
        // Inference runs on the thread pool, so that its parallel parts fork from a pool thread
        // instead of handing work in from outside each time.
        if self.device().is_autodiff() {
            self.run(batch, num_rollouts, train, trace, 1, false)
        } else {
            // The rollout runs in lanes where it can have the pool's threads to itself (see
            // `rollout_in_lanes`); a traced one records its first step on the way.
            let lanes = trace
                .is_none()
                .then(|| super::lanes(self.cfg.input_size))
                .flatten();
            let count = lanes.as_ref().map_or(1, |l| l.count);
            let host = trace.is_none() && host_rollout(&self.device());
            super::in_pool(|| self.run(batch, num_rollouts, train, trace, count, host))
        }
    }

    fn run(
        &self,
        batch: &Batch,
        num_rollouts: usize,
        train: bool,
        mut trace: Option<&mut Trace>,
        lanes: usize,
        host: bool,
    ) -> Result<Outputs, String> {
        let cfg = &self.cfg;
        let [b, n, c, h, w] = batch.images.dims();
        if n != cfg.input_size {
            return Err(format!(
                "the model takes {} history frames, the batch has {n}",
                cfg.input_size
            ));
        }
        if c != cfg.image_channels {
            return Err(format!(
                "the model takes {} image channels, the batch has {c}",
                cfg.image_channels
            ));
        }
        if h % 4 != 0 || w % 4 != 0 || h == 0 || w == 0 {
            return Err(format!(
                "image size {h}x{w} must be a positive multiple of 4"
            ));
        }
        let o = batch.objects;
        if o < 2 || batch.rois.len() != b * n * o {
            return Err(format!(
                "expected {} RoIs (B={b}, N={n}, O={o}), got {}",
                b * n * o,
                batch.rois.len()
            ));
        }
        if let Some(bad) = batch.rois.iter().flatten().find(|v| !v.is_finite()) {
            return Err(format!("RoI coordinate {bad} is not finite"));
        }
        if num_rollouts == 0 {
            return Err("the rollout needs at least one step".into());
        }
        if cfg.has_classifier() && num_rollouts < cfg.min_rollouts_for_classifier() {
            return Err(format!(
                "the success classifier needs at least {} rollout steps",
                cfg.min_rollouts_for_classifier()
            ));
        }
        let device = batch.images.device();
        let d = cfg.in_feat_dim;
        let p = cfg.roi_pool_size;
        let f = d * p * p;
        let prepared = self.prepared(b * o, host);
        // Autodiff records one graph, so training stays on one thread of ops.
        let parallel = !device.is_autodiff();
        let init = self.encode_with(&prepared.roi2state, batch, train, trace.as_deref_mut());
        let pairs = self.pairs(batch, &device);
        // Slot t holds the flattened states [B*O, F] of history frame t.
        let init = init.reshape([b, n, o, f]);
        let mut slots: Vec<Tensor<2>> = (0..n)
            .map(|t| {
                init.clone()
                    .slice([0..b, t..t + 1, 0..o, 0..f])
                    .reshape([b * o, f])
            })
            .collect();
        // The classifier reads states by index over the history frames, then the rollout.
        let history: Vec<Tensor<2>> = if cfg.has_classifier() {
            slots.clone()
        } else {
            vec![]
        };
        let states: Vec<Tensor<2>> = if let Some(host) = &prepared.host {
            host.rollout(&slots, num_rollouts, o, &batch.pair_valid, lanes)
        } else {
            let columns = prepared.form == Form::Columns;
            // The rollout's states as rows (the decoders' layout), whatever the form.
            let rows = |s: Tensor<2>| if columns { from_columns(s, b * o) } else { s };
            if columns {
                slots = slots.into_iter().map(|s| to_columns(s, d)).collect();
            }
            let mut states = Vec::with_capacity(num_rollouts);
            if lanes > 1 {
                let (graph, predictor) = (&prepared.graph, &prepared.predictor);
                states = rollout_in_lanes(
                    slots,
                    num_rollouts,
                    lanes,
                    |j, s: &Tensor<2>| predictor.part(j, graph[j].forward(s.clone(), b, &pairs)),
                    |parts| predictor.state(parts),
                );
            } else {
                for step in 0..num_rollouts {
                    let work: Vec<_> = slots.iter().zip(&prepared.graph).enumerate().collect();
                    let slot_net = |(j, (s, g)): &(usize, (&Tensor<2>, &PreparedNet))| {
                        let c = g.forward((*s).clone(), b, &pairs);
                        let graph0 = (*j == 0 && step == 0 && trace.is_some()).then(|| c.clone());
                        (prepared.predictor.part(*j, c), graph0)
                    };
                    let (parts, graph0): (Vec<Tensor<2>>, Vec<Option<Tensor<2>>>) = if parallel {
                        super::par_map(&work, slot_net)
                    } else {
                        work.iter().map(slot_net).collect()
                    }
                    .into_iter()
                    .unzip();
                    if let (Some(t), Some(c)) =
                        (trace.as_deref_mut(), graph0.into_iter().flatten().next())
                    {
                        t.graph0 = Some(rows(c).reshape([b * o, d, p, p]));
                    }
                    let s = prepared.predictor.state(parts);
                    if step == 0 {
                        if let Some(t) = trace.as_deref_mut() {
                            t.tensors.push((
                                "step0_state".into(),
                                rows(s.clone()).reshape([b * o, d, p, p]),
                            ));
                        }
                    }
                    states.push(s.clone());
                    slots.remove(0);
                    slots.push(s);
                }
            }
            states.into_iter().map(rows).collect()
        };
        // The decoders read each step's state and feed nothing back, so they run once on all
        // steps: one matmul of T*B*O rows instead of T thin ones.
        let t = num_rollouts;
        let all = Tensor::cat(states.clone(), 0).reshape([t * b, o, f]); // step-major
        let boxes = self
            .bbox_decoder
            .forward(all.clone())
            .reshape([t, b, o, 4])
            .swap_dims(0, 1); // [B, T, O, 4]
        let masks = self.mask_decoder.as_ref().map(|(m1, m2)| {
            let m = cfg.mask_size;
            sigmoid(m2.forward(relu(m1.forward(all))))
                .reshape([t, b, o, m * m])
                .swap_dims(0, 1)
                .reshape([b, t, o, m, m])
        });
        let score = match (&self.seq_feature, &self.seq_score) {
            (Some((f1, f2)), Some(sc)) => {
                let picked = &cfg.seq_picked_states;
                let k = picked.len();
                let states: Vec<Tensor<3>> = picked
                    .iter()
                    .map(|&i| {
                        let s = history.get(i).unwrap_or_else(|| &states[i - history.len()]);
                        s.clone().reshape([b, o, f])
                    })
                    .collect();
                let x = Tensor::cat(states, 0); // [K*B, O, F]
                let feat = relu(f2.forward(relu(f1.forward(x)))); // [K*B, O, D]
                let feat = feat.reshape([k, b, o, d]);
                let wts: Tensor<4> = Tensor::from_data(
                    TensorData::new(batch.object_weight.clone(), [1, b, o, 1]),
                    &device,
                );
                let num = (feat * wts.clone()).sum_dim(2); // [K, B, 1, D]
                let den = wts.sum_dim(2); // [1, B, 1, 1]
                let pooled = (num / den).reshape([k, b, d]);
                // Feature-major flattening: index = d * K + picked.
                let pooled = pooled.permute([1, 2, 0]).reshape([b, d * k]);
                Some(sigmoid(sc.forward(pooled)).reshape([b]))
            }
            _ => None,
        };
        Ok(Outputs {
            boxes,
            masks,
            score,
        })
    }
}

/// The rollout with the history slots' networks spread over `lanes` pool threads that stay in
/// it from the first step to the last, meeting at a barrier once a step (every slot's
/// predictor part ready). Every lane then forms the next state itself from the parts, the same
/// ops in the same order, so no lane waits for another to do it. Forking every step instead
/// runs a step on one thread whenever the other's wake-up comes later than the first runs out
/// of work; in the browser the lanes were faster in every interleaved comparison.
fn rollout_in_lanes<S: Clone + Send + Sync>(
    slots: Vec<S>,
    steps: usize,
    lanes: usize,
    part: impl Fn(usize, &S) -> S + Sync,
    next: impl Fn(Vec<S>) -> S + Sync,
) -> Vec<S> {
    let n = slots.len();
    // Two steps' parts: a lane may write the next step's while another still reads this one's
    // (it cannot get two steps ahead, as the barrier of the step between waits for the other).
    let parts: Mutex<[Vec<Option<S>>; 2]> = Mutex::new([vec![None; n], vec![None; n]]);
    let states = Mutex::new(Vec::new());
    let claimed: Vec<AtomicUsize> = (0..steps).map(|_| AtomicUsize::new(0)).collect();
    let barrier = super::StepBarrier::new(lanes);
    fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
        m.lock().unwrap_or_else(PoisonError::into_inner)
    }
    super::on_every_thread(|lane| {
        let mut history = slots.clone();
        for step in 0..steps {
            let buf = step % 2;
            // Slots go to whichever lane asks next: a lane the machine holds up takes fewer.
            while let Some(j) =
                Some(claimed[step].fetch_add(1, Ordering::Relaxed)).filter(|&j| j < n)
            {
                let p = part(j, &history[step + j]);
                lock(&parts)[buf][j] = Some(p);
            }
            barrier.wait();
            let step_parts: Vec<S> = lock(&parts)[buf]
                .iter()
                .map(|c| c.clone().expect("every slot's lane has run"))
                .collect();
            history.push(next(step_parts));
        }
        if lane == 0 {
            *lock(&states) = history.split_off(n);
        }
    });
    states.into_inner().unwrap_or_else(PoisonError::into_inner)
}

#[cfg(all(test, feature = "native"))]
mod tests {
    use super::*;

    fn max_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
        (a - b).abs().max().into_scalar::<f32>()
    }

    /// The rollout on host memory predicts what the backend's does, with extra layers in every
    /// stack, masks, the success classifier, a padded object and the rollout in lanes.
    #[test]
    fn host_rollout_matches_the_backend() {
        let device = Device::flex();
        let mut simb = RpinConfig::simb();
        (simb.in_feat_dim, simb.ve_feat_dim) = (16, 16);
        let phyre = RpinConfig {
            in_feat_dim: 8,
            ve_feat_dim: 8,
            input_size: 2,
            n_extra_reld_f: 1,
            n_extra_selfd_f: 1,
            n_extra_affector_f: 1,
            n_extra_aggregator_f: 1,
            n_extra_pred_f: 1,
            ..RpinConfig::phyre_small()
        };
        for cfg in [simb, phyre] {
            let model = Rpin::new(&cfg, 3, &device).unwrap();
            let o = cfg.max_num_objs;
            let b = if 2 * o <= COLUMN_ROWS { 2 } else { 1 };
            let mut batch = crate::bench::dummy_batch(&cfg, b, &device);
            // The last object of the last sample is padding.
            for i in 0..o {
                for j in 0..o {
                    if i == o - 1 || j == o - 1 {
                        batch.pair_valid[((b - 1) * o + i) * o + j] = 0.0;
                    }
                }
            }
            batch.object_weight[b * o - 1] = 0.0;
            assert!(model.prepared(b * o, true).host.is_some());
            let steps = cfg.min_rollouts_for_classifier().max(6);
            let lanes = super::super::lanes(cfg.input_size);
            let count = lanes.as_ref().map_or(1, |l| l.count);
            for lanes in [1, count] {
                let run = |host| {
                    super::super::in_pool(|| model.run(&batch, steps, false, None, lanes, host))
                        .unwrap()
                };
                let (want, got) = (run(false), run(true));
                let scale = want.boxes.clone().abs().max().into_scalar::<f32>();
                let diff = max_diff(want.boxes, got.boxes);
                // Only the order of float sums differs (measured 1e-8 to 3e-8 here).
                assert!(
                    scale > 1e-3 && diff < 1e-5 * scale,
                    "{} boxes, {lanes} lanes: {diff} of {scale}",
                    cfg.name
                );
                if let (Some(a), Some(b)) = (want.masks, got.masks) {
                    let diff = max_diff(a, b);
                    assert!(diff < 1e-5, "{} masks: {diff}", cfg.name);
                }
                if let (Some(a), Some(b)) = (want.score, got.score) {
                    let diff = max_diff(a, b);
                    assert!(diff < 1e-5, "{} score: {diff}", cfg.name);
                }
            }
        }
    }
}
