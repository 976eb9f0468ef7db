//! The interaction network of one history slot (`rpin/models/layers/CIN.py`), convolutional or
//! vector.
//!
//! The official code concatenates `[x_i, x_j]` for every ordered pair, scales by the pair's
//! validity, and convolves. A conv is linear, so `conv([x_i, x_j] * v) = v * (A x_i + B x_j) + b`
//! with `A`, `B` the two halves of the kernel: we run `A` and `B` once per object (O convs, not
//! O(O-1)) and form the pairs by broadcasting. Invalid pairs still add `ReLU(b)`, as officially.
//! Every conv runs on the flattened `P x P` states as a matmul (`Kernel`: unrolled, or im2col).

use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use super::config::Interaction;
use super::layers::{chain, join, Conv, FlatLayer, Init, Kernel, Lin, Visitor};

/// One `Conv2d + ReLU` (conv mode) or `Linear + ReLU` on the flattened state (vector mode).
pub enum Unit {
    Conv(Conv),
    Lin(Lin),
}

impl Unit {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        mode: Interaction,
        cin: usize,
        cout: usize,
        k: usize,
        pad: usize,
        p: usize,
        init: &mut Init,
        device: &Device,
    ) -> Self {
        match mode {
            Interaction::Conv => Unit::Conv(Conv::new(cin, cout, k, 1, pad, init, device)),
            Interaction::Vector => Unit::Lin(Lin::new(cin * p * p, cout * p * p, init, device)),
        }
    }

    /// The unit as a layer on flattened `p x p` states (see `Conv::flat` for `unroll`).
    pub fn flat(&self, p: usize, unroll: bool) -> FlatLayer {
        match self {
            Unit::Conv(c) => c.flat(p, unroll),
            Unit::Lin(l) => FlatLayer {
                kernel: Kernel::Matrix(l.weight_t.clone()),
                bias: l.bias.clone(),
            },
        }
    }

    /// The first pair layer without bias, on `x_i` and `x_j` at once: `x -> [A x, B x]`
    /// (`[n, 2F]`), with `A`, `B` the receiver and sender halves of the weight.
    fn split(&self, p: usize, unroll: bool) -> Kernel {
        match self {
            Unit::Lin(l) => {
                let m = l.weight_t.clone();
                let [f2, f] = m.dims();
                let h = f2 / 2;
                Kernel::Matrix(Tensor::cat(
                    vec![m.clone().slice([0..h, 0..f]), m.slice([h..f2, 0..f])],
                    1,
                ))
            }
            Unit::Conv(c) => {
                let w = &c.weight;
                let [cout, cin2, k, _] = w.dims();
                let a = w.clone().slice([0..cout, 0..cin2 / 2, 0..k, 0..k]);
                let b = w.clone().slice([0..cout, cin2 / 2..cin2, 0..k, 0..k]);
                Kernel::conv(&Tensor::cat(vec![a, b], 0), c.padding, p, unroll)
            }
        }
    }

    fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        match self {
            Unit::Conv(c) => c.visit(prefix, v),
            Unit::Lin(l) => l.visit(prefix, v),
        }
    }
}

/// `nn.Sequential` of units, official indices 0, 2, 4, ...
pub struct Stack(pub Vec<Unit>);

impl Stack {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        mode: Interaction,
        cin: usize,
        d: usize,
        extra: usize,
        extra_k: usize,
        extra_pad: usize,
        p: usize,
        init: &mut Init,
        device: &Device,
    ) -> Self {
        let mut units = vec![Unit::new(mode, cin, d, 3, 1, p, init, device)];
        for _ in 0..extra {
            units.push(Unit::new(mode, d, d, extra_k, extra_pad, p, init, device));
        }
        Stack(units)
    }

    pub fn flat(&self, p: usize, unroll: bool) -> Vec<FlatLayer> {
        self.0.iter().map(|u| u.flat(p, unroll)).collect()
    }

    fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        for (i, u) in self.0.iter_mut().enumerate() {
            u.visit(&join(prefix, &(2 * i).to_string()), v);
        }
    }
}

pub struct InterNet {
    self_dynamics: Stack,
    rel_dynamics: Stack,
    affector: Stack,
    aggregator: Stack,
}

/// Pair weights for one batch: `pair[b][i][j]` multiplies the concatenated pair features
/// (0 on the diagonal, which is never summed).
pub struct Pairs {
    /// `[B, O, O, 1]` validity of each ordered pair.
    pub valid: Tensor<4>,
    /// `[1, O, O, 1]`: 1 off the diagonal.
    pub offdiag: Tensor<4>,
}

impl InterNet {
    pub fn new(cfg: &super::config::RpinConfig, init: &mut Init, device: &Device) -> Self {
        let d = cfg.in_feat_dim;
        let (m, k, pad, p) = (
            cfg.interaction,
            cfg.extra_f_kernel,
            cfg.extra_f_padding,
            cfg.roi_pool_size,
        );
        InterNet {
            self_dynamics: Stack::new(m, d, d, cfg.n_extra_selfd_f, k, pad, p, init, device),
            rel_dynamics: Stack::new(m, 2 * d, d, cfg.n_extra_reld_f, k, pad, p, init, device),
            affector: Stack::new(m, d, d, cfg.n_extra_affector_f, k, pad, p, init, device),
            aggregator: Stack::new(
                m,
                2 * d,
                d,
                cfg.n_extra_aggregator_f,
                k,
                pad,
                p,
                init,
                device,
            ),
        }
    }

    /// The network's layers on flattened `P x P` states, for one forward pass.
    pub fn prepare(&self, p: usize, unroll: bool) -> PreparedNet {
        let rel = &self.rel_dynamics.0;
        let bias = rel[0].flat(p, unroll).bias;
        PreparedNet {
            pair: rel[0].split(p, unroll),
            pair_bias: bias,
            rel_rest: rel[1..].iter().map(|u| u.flat(p, unroll)).collect(),
            self_dynamics: self.self_dynamics.flat(p, unroll),
            affector: self.affector.flat(p, unroll),
            aggregator: self.aggregator.flat(p, unroll),
        }
    }

    pub fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        self.self_dynamics.visit(&join(prefix, "self_dynamics"), v);
        self.rel_dynamics.visit(&join(prefix, "rel_dynamics"), v);
        self.affector.visit(&join(prefix, "affector"), v);
        self.aggregator.visit(&join(prefix, "aggregator"), v);
    }
}

/// One slot's interaction network on flattened states (see `Conv::flat`).
#[derive(Clone)]
pub struct PreparedNet {
    pair: Kernel,
    pair_bias: Tensor<1>,
    rel_rest: Vec<FlatLayer>,
    self_dynamics: Vec<FlatLayer>,
    affector: Vec<FlatLayer>,
    aggregator: Vec<FlatLayer>,
}

impl PreparedNet {
    /// `x: [B*O, F]` flattened states -> `[B*O, F]`.
    pub fn forward(&self, x: Tensor<2>, batch: usize, pairs: &Pairs) -> Tensor<2> {
        let [bo, f] = x.dims();
        let o = bo / batch;
        let uv = self.pair.apply(x.clone());
        let u = uv.clone().slice([0..bo, 0..f]).reshape([batch, o, 1, f]);
        let v = uv.slice([0..bo, f..2 * f]).reshape([batch, 1, o, f]);
        let mut r =
            relu((u + v) * pairs.valid.clone() + self.pair_bias.clone().reshape([1, 1, 1, f]));
        if !self.rel_rest.is_empty() {
            r = chain(&self.rel_rest, r.reshape([batch * o * o, f])).reshape([batch, o, o, f]);
        }
        let r = (r * pairs.offdiag.clone()).sum_dim(2).reshape([bo, f]);
        let s = chain(&self.self_dynamics, x.clone());
        let a = chain(&self.affector, s + r);
        chain(&self.aggregator, Tensor::cat(vec![a, x], 1))
    }
}
