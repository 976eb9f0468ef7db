//! The interaction network of one history slot (`rpin/models/layers/CIN.py`), convolutional or
//! vector.
//!
//! The official code concatenates `[x_i, x_j]` for every ordered pair, scales by the pair's
//! validity, and convolves. A conv is linear, so `conv([x_i, x_j] * v) = v * (A x_i + B x_j) + b`
//! with `A`, `B` the two halves of the kernel: we run `A` and `B` once per object (O convs, not
//! O(O-1)) and form the pairs by broadcasting. Invalid pairs still add `ReLU(b)`, as officially.

use burn::tensor::activation::relu;
use burn::tensor::module::conv2d;
use burn::tensor::{Device, Tensor};

use super::config::Interaction;
use super::layers::{join, Conv, Init, Lin, Visitor};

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

    /// `x: [n, C, P, P]` -> `[n, C', P, P]`, ReLU applied.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        match self {
            Unit::Conv(c) => relu(c.forward(x)),
            Unit::Lin(l) => {
                let [n, c, p, _] = x.dims();
                let y = relu(l.forward(x.reshape([n, c * p * p])));
                let f = y.dims()[1];
                y.reshape([n, f / (p * p), p, p])
            }
        }
    }

    /// The pair layer's two halves without bias: `(A x, B x)` flattened to `[n, F]`, and the
    /// bias laid out as `[F]`.
    fn split(&self, x: Tensor<4>) -> (Tensor<2>, Tensor<2>, Tensor<1>) {
        let [n, d, p, _] = x.dims();
        let f = d * p * p;
        match self {
            Unit::Conv(c) => {
                let [cout, cin2, k, _] = c.weight.dims();
                let a = c.weight.clone().slice([0..cout, 0..cin2 / 2, 0..k, 0..k]);
                let b = c
                    .weight
                    .clone()
                    .slice([0..cout, cin2 / 2..cin2, 0..k, 0..k]);
                let w = Tensor::cat(vec![a, b], 0);
                let y = conv2d(x, w, None, c.options()); // [n, 2*cout, P, P]
                let y = y.reshape([n, 2, cout * p * p]);
                let u = y
                    .clone()
                    .slice([0..n, 0..1, 0..cout * p * p])
                    .reshape([n, f]);
                let v = y.slice([0..n, 1..2, 0..cout * p * p]).reshape([n, f]);
                let bias = c
                    .bias
                    .clone()
                    .reshape([cout, 1])
                    .expand([cout, p * p])
                    .reshape([cout * p * p]);
                (u, v, bias)
            }
            Unit::Lin(l) => {
                let [din2, dout] = l.weight_t.dims();
                let xf = x.reshape([n, f]);
                let a = l.weight_t.clone().slice([0..din2 / 2, 0..dout]);
                let b = l.weight_t.clone().slice([din2 / 2..din2, 0..dout]);
                (xf.clone().matmul(a), xf.matmul(b), l.bias.clone())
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

    pub fn forward(&self, mut x: Tensor<4>) -> Tensor<4> {
        for u in &self.0 {
            x = u.forward(x);
        }
        x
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

    /// `x: [B*O, D, P, P]` -> `[B*O, D, P, P]`.
    pub fn forward(&self, x: Tensor<4>, batch: usize, pairs: &Pairs) -> Tensor<4> {
        let [bo, d, p, _] = x.dims();
        let o = bo / batch;
        let f = d * p * p;
        let (u, v, bias) = self.rel_dynamics.0[0].split(x.clone());
        let u = u.reshape([batch, o, 1, f]);
        let v = v.reshape([batch, 1, o, f]);
        let mut r = relu((u + v) * pairs.valid.clone() + bias.reshape([1, 1, 1, f]));
        if self.rel_dynamics.0.len() > 1 {
            let mut y = r.reshape([batch * o * o, d, p, p]);
            for unit in &self.rel_dynamics.0[1..] {
                y = unit.forward(y);
            }
            r = y.reshape([batch, o, o, f]);
        }
        let r = (r * pairs.offdiag.clone())
            .sum_dim(2)
            .reshape([bo, d, p, p]);
        let s = self.self_dynamics.forward(x.clone());
        let a = self.affector.forward(s + r);
        self.aggregator.forward(Tensor::cat(vec![a, x], 1))
    }

    pub fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        self.self_dynamics.visit(&join(prefix, "self_dynamics"), v);
        self.rel_dynamics.visit(&join(prefix, "rel_dynamics"), v);
        self.affector.visit(&join(prefix, "affector"), v);
        self.aggregator.visit(&join(prefix, "aggregator"), v);
    }
}
