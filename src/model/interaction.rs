//! The interaction network of one history slot (`rpin/models/layers/CIN.py`), convolutional or
//! vector.
//!
//! The official code concatenates `[x_i, x_j]` for every ordered pair, scales by the pair's
//! validity, and convolves. A conv is linear, so `conv([x_i, x_j] * v) = v * (A x_i + B x_j) + b`
//! with `A`, `B` the two halves of the kernel: we run `A` and `B` once per object (O convs, not
//! O(O-1)) and form the pairs by broadcasting. Invalid pairs still add `ReLU(b)`, as officially.
//! Every conv runs on the flattened `P x P` states as a matmul (`Kernel`: unrolled, or im2col).

use std::ops::Range;

use super::kinks::relu;
use burn::tensor::{Device, Tensor};

use super::config::Interaction;
use super::host::{
    add_into, add_relu, chain as host_chain, relu as host_relu, values, HostConv, HostLayer,
};
use super::layers::{chain, join, Conv, FlatLayer, Form, Init, Kernel, Lin, Visitor};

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

    /// The unit as a layer on flattened `p x p` states in `form` (vector units: rows only).
    pub fn flat(&self, p: usize, form: Form) -> FlatLayer {
        match self {
            Unit::Conv(c) => c.flat(p, form),
            Unit::Lin(l) => FlatLayer {
                kernel: Kernel::Matrix(l.weight_t.clone()),
                bias: l.bias.clone().unsqueeze(),
            },
        }
    }

    /// The unit's weight on input channels `r` only (no bias), to be fused by `fuse`.
    fn inputs(&self, r: Range<usize>, p: usize) -> Part {
        match self {
            Unit::Conv(c) => {
                let [cout, _, k, _] = c.weight.dims();
                Part::Conv(c.weight.clone().slice([0..cout, r, 0..k, 0..k]), c.padding)
            }
            Unit::Lin(l) => {
                let [_, dout] = l.weight_t.dims();
                let pp = p * p;
                Part::Lin(
                    l.weight_t
                        .clone()
                        .slice([r.start * pp..r.end * pp, 0..dout]),
                )
            }
        }
    }

    /// The bias laid out for `form`'s output (see `Conv::form_bias`).
    fn form_bias(&self, p: usize, form: Form) -> Tensor<1> {
        match self {
            Unit::Conv(c) => c.form_bias(p, form),
            Unit::Lin(l) => l.bias.clone(),
        }
    }

    /// The conv unit's kernel on input channels `r` as a host conv (None in vector mode).
    fn host_inputs(&self, r: Range<usize>, p: usize) -> Option<HostConv> {
        match self.inputs(r, p) {
            Part::Conv(w, pad) => HostConv::new(&w, pad),
            Part::Lin(_) => None,
        }
    }

    /// The bias per output channel, as states held channel by channel take it.
    fn host_bias(&self, p: usize) -> Vec<f32> {
        values(&self.form_bias(p, Form::Columns))
    }

    fn host(&self) -> Option<HostLayer> {
        match self {
            Unit::Conv(c) => HostLayer::new(&c.weight, &c.bias, c.padding),
            Unit::Lin(_) => None,
        }
    }

    fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        match self {
            Unit::Conv(c) => c.visit(prefix, v),
            Unit::Lin(l) => l.visit(prefix, v),
        }
    }
}

/// Part of a unit's weight (see `Unit::inputs`).
enum Part {
    Conv(Tensor<4>, usize),
    Lin(Tensor<2>),
}

/// Parts applied to the same input as one kernel whose outputs are the parts' outputs side by
/// side (one gather and one wide matmul instead of one per part). All parts share one mode, as
/// every unit of a network does.
fn fuse(parts: Vec<Part>, p: usize, form: Form) -> Kernel {
    let (mut convs, mut lins, mut pad) = (Vec::new(), Vec::new(), 0);
    for part in parts {
        match part {
            Part::Conv(w, pd) => {
                pad = pd;
                convs.push(w);
            }
            Part::Lin(m) => lins.push(m),
        }
    }
    if lins.is_empty() {
        Kernel::conv(&Tensor::cat(convs, 0), pad, p, form)
    } else {
        Kernel::Matrix(Tensor::cat(lins, 1))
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

    fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        for (i, u) in self.0.iter_mut().enumerate() {
            u.visit(&join(prefix, &(2 * i).to_string()), v);
        }
    }
}

/// Units as layers on flattened `p x p` states (see `Unit::flat`).
fn flat(units: &[Unit], p: usize, form: Form) -> Vec<FlatLayer> {
    units.iter().map(|u| u.flat(p, form)).collect()
}

pub struct InterNet {
    /// State channels.
    d: usize,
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
            d,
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

    /// The network's layers on flattened `P x P` states in `form`, for one forward pass
    /// (`Form::Columns` for conv interaction only).
    pub fn prepare(&self, p: usize, form: Form) -> PreparedNet {
        let d = self.d;
        let (rel, selfd, agg) = (
            &self.rel_dynamics.0,
            &self.self_dynamics.0,
            &self.aggregator.0,
        );
        PreparedNet {
            xside: fuse(
                vec![
                    rel[0].inputs(0..d, p),
                    rel[0].inputs(d..2 * d, p),
                    selfd[0].inputs(0..d, p),
                    agg[0].inputs(d..2 * d, p),
                ],
                p,
                form,
            ),
            pair_bias: rel[0].form_bias(p, form),
            rel_rest: flat(&rel[1..], p, form),
            self_bias: selfd[0].form_bias(p, form),
            self_rest: flat(&selfd[1..], p, form),
            affector: flat(&self.affector.0, p, form),
            agg_a: fuse(vec![agg[0].inputs(0..d, p)], p, form),
            agg_bias: agg[0].form_bias(p, form),
            agg_rest: flat(&agg[1..], p, form),
            columns: form == Form::Columns,
        }
    }

    /// The network on host memory (`super::host`); conv interaction only.
    pub fn host(&self, p: usize) -> Option<HostNet> {
        let d = self.d;
        let (rel, selfd, agg) = (
            &self.rel_dynamics.0,
            &self.self_dynamics.0,
            &self.aggregator.0,
        );
        let layers = |units: &[Unit]| units.iter().map(Unit::host).collect::<Option<Vec<_>>>();
        Some(HostNet {
            d,
            p,
            xside: HostConv::side_by_side(&[
                rel[0].host_inputs(0..d, p)?,
                rel[0].host_inputs(d..2 * d, p)?,
                selfd[0].host_inputs(0..d, p)?,
                agg[0].host_inputs(d..2 * d, p)?,
            ]),
            pair_bias: rel[0].host_bias(p),
            rel_rest: layers(&rel[1..])?,
            self_bias: selfd[0].host_bias(p),
            self_rest: layers(&selfd[1..])?,
            affector: layers(&self.affector.0)?,
            agg_a: agg[0].host_inputs(0..d, p)?,
            agg_bias: agg[0].host_bias(p),
            agg_rest: layers(&agg[1..])?,
        })
    }

    pub fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        self.self_dynamics.visit(&join(prefix, "self_dynamics"), v);
        self.rel_dynamics.visit(&join(prefix, "rel_dynamics"), v);
        self.affector.visit(&join(prefix, "affector"), v);
        self.aggregator.visit(&join(prefix, "aggregator"), v);
    }
}

/// One slot's interaction network on flattened states (see `Conv::flat`). The first layers of
/// the pair, self-dynamics and aggregator stacks all read `x` (the aggregator reads `[a, x]`, so
/// its `x` half is linear in `x` alone): they run as one kernel, `xside`.
#[derive(Clone)]
pub struct PreparedNet {
    /// `x -> [A x, B x, S x, G x]` without biases: the pair layer's receiver and sender halves,
    /// the first self-dynamics layer, and the `x` half of the first aggregator layer.
    xside: Kernel,
    pair_bias: Tensor<1>,
    rel_rest: Vec<FlatLayer>,
    self_bias: Tensor<1>,
    self_rest: Vec<FlatLayer>,
    affector: Vec<FlatLayer>,
    /// The `a` half of the first aggregator layer.
    agg_a: Kernel,
    agg_bias: Tensor<1>,
    agg_rest: Vec<FlatLayer>,
    /// States as columns (`Form::Columns`), biases per channel.
    columns: bool,
}

impl PreparedNet {
    /// `x: [B*O, F]` flattened states -> `[B*O, F]` (as columns `[D, B*O*P*P]` where prepared
    /// so).
    pub fn forward(&self, x: Tensor<2>, batch: usize, pairs: &Pairs) -> Tensor<2> {
        if self.columns {
            return self.forward_columns(x, batch, pairs);
        }
        let [bo, f] = x.dims();
        let o = bo / batch;
        let z = self.xside.apply(x);
        let part = |i: usize| z.clone().slice([0..bo, i * f..(i + 1) * f]);
        let u = part(0).reshape([batch, o, 1, f]);
        let v = part(1).reshape([batch, 1, o, f]);
        let mut r =
            relu((u + v) * pairs.valid.clone() + self.pair_bias.clone().reshape([1, 1, 1, f]));
        if !self.rel_rest.is_empty() {
            r = chain(&self.rel_rest, r.reshape([batch * o * o, f])).reshape([batch, o, o, f]);
        }
        let r = (r * pairs.offdiag.clone()).sum_dim(2).reshape([bo, f]);
        let s = chain(
            &self.self_rest,
            relu(part(2) + self.self_bias.clone().unsqueeze::<2>()),
        );
        let a = chain(&self.affector, s + r);
        let g = relu(self.agg_a.apply(a) + part(3) + self.agg_bias.clone().unsqueeze::<2>());
        chain(&self.agg_rest, g)
    }

    /// `forward` on states as columns: the same ops, broadcast over `[D, B, O, O, P*P]`.
    fn forward_columns(&self, x: Tensor<2>, batch: usize, pairs: &Pairs) -> Tensor<2> {
        let [d, cols] = x.dims();
        let [_, o, _, _] = pairs.valid.dims();
        let pp = cols / (batch * o);
        let z = self.xside.apply(x);
        let part = |i: usize| z.clone().slice([i * d..(i + 1) * d, 0..cols]);
        let channel = |b: &Tensor<1>| b.clone().reshape([d, 1]);
        let u = part(0).reshape([d, batch, o, 1, pp]);
        let v = part(1).reshape([d, batch, 1, o, pp]);
        let valid = pairs.valid.clone().reshape([1, batch, o, o, 1]);
        let mut r = relu((u + v) * valid + self.pair_bias.clone().reshape([d, 1, 1, 1, 1]));
        if !self.rel_rest.is_empty() {
            r = chain(&self.rel_rest, r.reshape([d, batch * o * o * pp]))
                .reshape([d, batch, o, o, pp]);
        }
        let offdiag = pairs.offdiag.clone().reshape([1, 1, o, o, 1]);
        let r = (r * offdiag).sum_dim(3).reshape([d, cols]);
        let s = chain(&self.self_rest, relu(part(2) + channel(&self.self_bias)));
        let a = chain(&self.affector, s + r);
        let g = relu(self.agg_a.apply(a) + part(3) + channel(&self.agg_bias));
        chain(&self.agg_rest, g)
    }
}

/// `PreparedNet` on host memory, states channels-last `[P*P][D]` (see `super::host`).
#[derive(Clone, Debug)]
pub struct HostNet {
    d: usize,
    p: usize,
    /// `x -> [A x, B x, S x, G x]`, as `PreparedNet::xside`.
    xside: HostConv,
    pair_bias: Vec<f32>,
    rel_rest: Vec<HostLayer>,
    self_bias: Vec<f32>,
    self_rest: Vec<HostLayer>,
    affector: Vec<HostLayer>,
    agg_a: HostConv,
    agg_bias: Vec<f32>,
    agg_rest: Vec<HostLayer>,
}

impl HostNet {
    /// `x`: `B*O` states -> `B*O` states; `valid`: `[B][O][O]` pair validity.
    pub fn forward(&self, x: &[f32], objects: usize, valid: &[f32]) -> Vec<f32> {
        let (d, p) = (self.d, self.p);
        let pp = p * p;
        let bo = x.len() / (pp * d);
        let z = self.xside.apply(x, p);
        let wide = self.xside.cout();
        // Channels `part*d..(part+1)*d` of `z` at pixel `q` of state `s`.
        let at = |s: usize, q: usize, part: usize| (s * pp + q) * wide + part * d;
        let mut r = vec![0.0; bo * pp * d];
        for i in 0..bo {
            let (b, oi) = (i / objects, i % objects);
            for oj in (0..objects).filter(|&oj| oj != oi) {
                let j = b * objects + oj;
                let v = valid[i * objects + oj];
                let mut pair = vec![0.0; pp * d];
                for q in 0..pp {
                    let (u, w) = (&z[at(i, q, 0)..][..d], &z[at(j, q, 1)..][..d]);
                    for c in 0..d {
                        pair[q * d + c] = host_relu((u[c] + w[c]) * v + self.pair_bias[c]);
                    }
                }
                let pair = host_chain(&self.rel_rest, pair, p);
                add_into(&mut r[i * pp * d..(i + 1) * pp * d], &pair);
            }
        }
        let part = |k: usize| -> Vec<f32> {
            let mut out = Vec::with_capacity(bo * pp * d);
            for px in z.chunks(wide) {
                out.extend_from_slice(&px[k * d..(k + 1) * d]);
            }
            out
        };
        let mut s = part(2);
        add_relu(&mut s, &self.self_bias);
        let mut s = host_chain(&self.self_rest, s, p);
        add_into(&mut s, &r);
        let a = host_chain(&self.affector, s, p);
        let mut g = self.agg_a.apply(&a, p);
        add_into(&mut g, &part(3));
        add_relu(&mut g, &self.agg_bias);
        host_chain(&self.agg_rest, g, p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::RpinConfig;
    use crate::model::layers::{from_columns, tensor, to_columns};
    use burn::tensor::TensorData;

    impl Unit {
        /// The unit with its ReLU on `[N, C, P, P]` maps, as the official `nn.Sequential`.
        fn reference(&self, x: Tensor<4>) -> Tensor<4> {
            match self {
                Unit::Conv(c) => relu(c.forward(x)),
                Unit::Lin(l) => {
                    let [n, c, p, _] = x.dims();
                    let y = relu(l.forward(x.reshape([n, c * p * p])));
                    let [_, out] = y.dims();
                    y.reshape([n, out / (p * p), p, p])
                }
            }
        }
    }

    fn stack(s: &Stack, mut x: Tensor<4>) -> Tensor<4> {
        for u in &s.0 {
            x = u.reference(x);
        }
        x
    }

    /// The official formula, pair by pair: `r_i = sum_{j != i} f_R([x_i, x_j] * v_ij)`,
    /// `out_i = f_A([f_Z(f_O(x_i) + r_i), x_i])`.
    fn reference(net: &InterNet, x: Tensor<4>, b: usize, valid: &[f32]) -> Tensor<4> {
        let [bo, _, _, _] = x.dims();
        let o = bo / b;
        let obj = |k: usize| x.clone().narrow(0, k, 1);
        let mut out = Vec::new();
        for bi in 0..b {
            for i in 0..o {
                let xi = obj(bi * o + i);
                let mut r = stack(&net.self_dynamics, xi.clone()).zeros_like();
                for j in (0..o).filter(|&j| j != i) {
                    let v = valid[(bi * o + i) * o + j];
                    let pair = Tensor::cat(vec![xi.clone(), obj(bi * o + j)], 1).mul_scalar(v);
                    r = r + stack(&net.rel_dynamics, pair);
                }
                let a = stack(&net.affector, stack(&net.self_dynamics, xi.clone()) + r);
                out.push(stack(&net.aggregator, Tensor::cat(vec![a, xi], 1)));
            }
        }
        Tensor::cat(out, 0)
    }

    /// The prepared network (fused first layers, pairs by broadcasting) computes the official
    /// formula, in both interaction modes, with extra layers everywhere and invalid pairs.
    #[test]
    fn prepared_net_matches_the_pairwise_formula() {
        let device = Device::flex();
        for mode in [Interaction::Conv, Interaction::Vector] {
            let mut cfg = RpinConfig::simb();
            cfg.interaction = mode;
            cfg.in_feat_dim = 4;
            cfg.roi_pool_size = 3;
            cfg.n_extra_selfd_f = 1;
            cfg.n_extra_reld_f = 1;
            cfg.n_extra_affector_f = 1;
            cfg.n_extra_aggregator_f = 1;
            let mut init = Init::new(7);
            let net = InterNet::new(&cfg, &mut init, &device);
            let (b, o, d, p) = (2, 3, 4, 3);
            let x = tensor(
                init.uniform(b * o * d * p * p, 1.0),
                [b * o, d, p, p],
                &device,
            );
            // Object 2 of the second sample is padding: its pairs are invalid.
            let valid: Vec<f32> = (0..b * o * o)
                .map(|k| {
                    let (bi, i, j) = (k / (o * o), k / o % o, k % o);
                    if i == j || (bi == 1 && (i == 2 || j == 2)) {
                        0.0
                    } else {
                        1.0
                    }
                })
                .collect();
            let off: Vec<f32> = (0..o * o)
                .map(|k| if k / o == k % o { 0.0 } else { 1.0 })
                .collect();
            let pairs = Pairs {
                valid: Tensor::from_data(TensorData::new(valid.clone(), [b, o, o, 1]), &device),
                offdiag: Tensor::from_data(TensorData::new(off, [1, o, o, 1]), &device),
            };
            let want = reference(&net, x.clone(), b, &valid).reshape([b * o, d * p * p]);
            let forms = match mode {
                Interaction::Conv => vec![Form::Patches, Form::Unrolled, Form::Columns],
                Interaction::Vector => vec![Form::Patches, Form::Unrolled],
            };
            for form in forms {
                let rows = x.clone().reshape([b * o, d * p * p]);
                let net = net.prepare(p, form);
                let got = if form == Form::Columns {
                    from_columns(net.forward(to_columns(rows, d), b, &pairs), b * o)
                } else {
                    net.forward(rows, b, &pairs)
                };
                let diff = (got - want.clone()).abs().max().into_scalar::<f32>();
                assert!(diff < 1e-5, "{mode:?} {form:?}: {diff}");
            }
        }
    }
}
