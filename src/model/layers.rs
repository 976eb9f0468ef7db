//! Leaf layers with the official PyTorch parameter layout, plus the parameter visitor that
//! names every tensor exactly as the official `state_dict` does.

use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use super::kinks::relu;
use burn::tensor::module::{batch_norm_train, conv2d};
use burn::tensor::ops::{ConvOptions, PadMode};
use burn::tensor::{Device, Int, Tensor, TensorData};

/// What a visited tensor is: trainable, or a BatchNorm running statistic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Param,
    Buffer,
}

/// Walks every tensor of a model under its official name. Linear weights are stored
/// transposed (`[in, out]`) and visited through `linear_weight`, in official `[out, in]` order
/// of shape.
pub trait Visitor {
    fn tensor1(&mut self, name: &str, t: &mut Tensor<1>, kind: Kind);
    fn tensor4(&mut self, name: &str, t: &mut Tensor<4>);
    fn linear_weight(&mut self, name: &str, t: &mut Tensor<2>);
}

/// Something done to every trainable tensor (BatchNorm statistics excluded), whatever its rank;
/// linear weights come in their stored `[in, out]` layout. Visit with [`Params`].
pub trait ParamFn {
    fn param<const D: usize>(&mut self, name: &str, t: &mut Tensor<D>);
}

/// A [`Visitor`] that hands every trainable tensor to a [`ParamFn`].
pub struct Params<'a, P: ParamFn>(pub &'a mut P);

impl<P: ParamFn> Visitor for Params<'_, P> {
    fn tensor1(&mut self, name: &str, t: &mut Tensor<1>, kind: Kind) {
        if kind == Kind::Param {
            self.0.param(name, t);
        }
    }
    fn tensor4(&mut self, name: &str, t: &mut Tensor<4>) {
        self.0.param(name, t);
    }
    fn linear_weight(&mut self, name: &str, t: &mut Tensor<2>) {
        self.0.param(name, t);
    }
}

pub fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_string()
    } else {
        format!("{prefix}.{name}")
    }
}

pub fn tensor<const D: usize>(data: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// Makes a fresh parameter leaf: tracked when the device records gradients.
pub fn leaf<const D: usize>(t: Tensor<D>) -> Tensor<D> {
    if t.device().is_autodiff() {
        t.require_grad()
    } else {
        t
    }
}

/// Deterministic uniform initialiser (PyTorch's default for conv and linear layers is
/// U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for both weight and bias).
pub struct Init {
    state: u64,
}

impl Init {
    pub fn new(seed: u64) -> Self {
        Init {
            state: seed ^ 0x9E37_79B9_7F4A_7C15,
        }
    }

    fn next_f32(&mut self) -> f32 {
        // SplitMix64: good enough for initial weights, and the same on every platform.
        let z = crate::hash::splitmix64(self.state);
        self.state = self.state.wrapping_add(crate::hash::SPLITMIX_STEP);
        (z >> 40) as f32 / (1u64 << 24) as f32
    }

    pub fn uniform(&mut self, n: usize, bound: f32) -> Vec<f32> {
        (0..n)
            .map(|_| (self.next_f32() * 2.0 - 1.0) * bound)
            .collect()
    }
}

/// A gather index kept for the last key it was built for (an input size, a number of states),
/// so that calls with the same shapes do not build it again. Clones share it.
#[derive(Clone)]
pub struct IndexCache<K>(Arc<Mutex<Option<Keyed<K>>>>);

/// A gather index and the key it was built for.
type Keyed<K> = (K, Tensor<1, Int>);

impl<K: PartialEq + Copy> IndexCache<K> {
    fn new() -> Self {
        IndexCache(Arc::new(Mutex::new(None)))
    }

    /// The index for `key`, from `build` (see `indices`) where the last one was for another key.
    fn get(&self, key: K, device: &Device, build: impl FnOnce() -> Vec<i64>) -> Tensor<1, Int> {
        let mut cached = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        match cached.as_ref() {
            Some((k, index)) if *k == key => index.clone(),
            _ => {
                let index = indices(build(), device);
                *cached = Some((key, index.clone()));
                index
            }
        }
    }
}

/// The pixel of a `p x p` map that output `(oy, ox)` reads through tap `(ky, kx)` of a stride-1
/// conv padded by `pad` (`None` in the padding), as `y * p + x`.
fn tap_source(oy: usize, ox: usize, ky: usize, kx: usize, pad: usize, p: usize) -> Option<usize> {
    let y = (oy + ky).checked_sub(pad).filter(|&y| y < p)?;
    let x = (ox + kx).checked_sub(pad).filter(|&x| x < p)?;
    Some(y * p + x)
}

pub struct Conv {
    pub weight: Tensor<4>,
    pub bias: Tensor<1>,
    pub stride: usize,
    pub padding: usize,
    /// `forward_patches`' gather index, by input size `[h, w]` (it depends on nothing else).
    patch_index: IndexCache<[usize; 2]>,
}

impl Conv {
    pub fn new(
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        padding: usize,
        init: &mut Init,
        device: &Device,
    ) -> Self {
        let bound = 1.0 / ((cin * k * k) as f32).sqrt();
        Conv {
            weight: leaf(tensor(
                init.uniform(cout * cin * k * k, bound),
                [cout, cin, k, k],
                device,
            )),
            bias: leaf(tensor(init.uniform(cout, bound), [cout], device)),
            stride,
            padding,
            patch_index: IndexCache::new(),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [cout, cin, k, _] = self.weight.dims();
        if k == 1 && self.stride == 1 && self.padding == 0 {
            // A 1x1 conv is a matmul over channels. The backends' generic conv weight
            // gradient (a conv with the whole map as kernel) ran 2.5x (flex) to 4.8x (tch)
            // slower than this form's forward and backward together.
            let [n, _, h, w] = x.dims();
            let y = self
                .weight
                .clone()
                .reshape([1, cout, cin])
                .matmul(x.reshape([n, cin, h * w]))
                + self.bias.clone().reshape([1, cout, 1]);
            return y.reshape([n, cout, h, w]);
        }
        if cin <= 4 && k > 1 && !x.device().is_autodiff() {
            return self.forward_patches(x);
        }
        #[cfg(feature = "native")]
        if x.device().is_autodiff() && super::batch_norm::is_flex(&x.device()) {
            // On burn-flex the bias is added on its own, so its gradient is summed over one
            // axis at a time (batch, rows, columns), not in one float32 sum over every output
            // position. Before a BatchNorm that gradient is zero but for rounding, and the
            // shorter sums round less (the official fixtures' tolerance for it is PyTorch's own
            // rounding). LibTorch's conv rounds it as PyTorch does. Stride-1 convs run as
            // batched products (`fused_conv`), several times faster than burn-flex's conv.
            let y = if self.stride == 1 {
                super::fused_conv::conv_stride1(x, self.weight.clone(), self.padding)
            } else {
                conv2d(x, self.weight.clone(), None, self.options())
            };
            return y + self.bias.clone().reshape([1, cout, 1, 1]);
        }
        conv2d(
            x,
            self.weight.clone(),
            Some(self.bias.clone()),
            self.options(),
        )
    }

    /// The conv as one gather and one matmul (im2col), for inference on inputs with few
    /// channels (the backbone's first, 7x7 conv on RGB): the CPU backend's direct path for
    /// such convs ran 5x slower than its matmul in the browser.
    fn forward_patches(&self, x: Tensor<4>) -> Tensor<4> {
        let [cout, cin, k, _] = self.weight.dims();
        let [n, _, h, w] = x.dims();
        let (s, pad) = (self.stride, self.padding);
        let (hp, wp) = (h + 2 * pad, w + 2 * pad);
        let (oh, ow) = ((hp - k) / s + 1, (wp - k) / s + 1);
        let index = self.patch_index.get([h, w], &x.device(), || {
            let mut index = Vec::with_capacity(oh * ow * cin * k * k);
            for oy in 0..oh {
                for ox in 0..ow {
                    for ci in 0..cin {
                        for ky in 0..k {
                            let row = ci * hp * wp + (oy * s + ky) * wp + ox * s;
                            index.extend((row..row + k).map(|i| i as i64));
                        }
                    }
                }
            }
            index
        });
        let ckk = cin * k * k;
        let y = x
            .pad((pad, pad, pad, pad), PadMode::Constant(0.0))
            .reshape([n, cin * hp * wp])
            .select(1, index)
            .reshape([n * oh * ow, ckk])
            .matmul(kernel_matrix(&self.weight))
            + self.bias.clone().unsqueeze::<2>();
        y.reshape([n, oh * ow, cout])
            .swap_dims(1, 2)
            .reshape([n, cout, oh, ow])
    }

    /// This conv on `p x p` maps (stride 1, size-preserving padding) as a layer on flattened
    /// states in `form`.
    pub fn flat(&self, p: usize, form: Form) -> FlatLayer {
        let [_, _, k, _] = self.weight.dims();
        debug_assert!(self.stride == 1 && k == 2 * self.padding + 1);
        FlatLayer {
            kernel: Kernel::conv(&self.weight, self.padding, p, form),
            bias: form.bias(self.form_bias(p, form)),
        }
    }

    /// The bias laid out for `form`'s outputs: per channel for states as columns.
    pub fn form_bias(&self, p: usize, form: Form) -> Tensor<1> {
        match form {
            Form::Columns => self.bias.clone(),
            Form::Unrolled | Form::Patches => self.flat_bias(p),
        }
    }

    /// The bias laid out like the `(c, y, x)`-flattened output on `p x p` maps.
    pub fn flat_bias(&self, p: usize) -> Tensor<1> {
        let [cout] = self.bias.dims();
        self.bias
            .clone()
            .reshape([cout, 1])
            .expand([cout, p * p])
            .reshape([cout * p * p])
    }

    pub fn options(&self) -> ConvOptions<2> {
        ConvOptions::new(
            [self.stride, self.stride],
            [self.padding, self.padding],
            [1, 1],
            1,
        )
    }

    pub fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        v.tensor4(&join(prefix, "weight"), &mut self.weight);
        v.tensor1(&join(prefix, "bias"), &mut self.bias, Kind::Param);
    }
}

/// A conv kernel `[Cout, Cin, k, k]` on `p x p` maps unrolled into one `[Cin*p*p, Cout*p*p]`
/// matrix: `M[ci, iy, ix, co, oy, ox] = W[co, ci, iy - oy + pad, ix - ox + pad]` (0 outside the
/// kernel). With the kernel zero-padded by `p - 1`, each output pixel's block is a slice. Built
/// from tensor ops, so gradients flow back to the kernel.
pub fn unrolled(weight: &Tensor<4>, pad: usize, p: usize) -> Tensor<2> {
    let [cout, cin, _, _] = weight.dims();
    let q = p - 1;
    let wp = weight.clone().pad((q, q, q, q), PadMode::Constant(0.0));
    let mut blocks = Vec::with_capacity(p * p);
    for oy in 0..p {
        for ox in 0..p {
            let (a, b) = (pad + q - oy, pad + q - ox);
            blocks.push(wp.clone().slice([0..cout, 0..cin, a..a + p, b..b + p]));
        }
    }
    let pp = p * p;
    Tensor::stack::<5>(blocks, 0) // [pp_out, co, ci, p, p]
        .reshape([pp, cout, cin, pp])
        .permute([2, 3, 1, 0])
        .reshape([cin * pp, cout * pp])
}

/// A conv kernel `[Cout, Cin, k, k]` as the matrix `[Cin*k*k, Cout]` that im2col patches
/// multiply, contiguous (the reshape of the permuted view copies): a transposed view made the
/// CPU backend's gemm repack the kernel on every call.
fn kernel_matrix(weight: &Tensor<4>) -> Tensor<2> {
    let [cout, cin, k, _] = weight.dims();
    weight
        .clone()
        .permute([1, 2, 3, 0])
        .reshape([cin * k * k, cout])
}

/// How layers on `p x p` states hold them and run convs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Form {
    /// States as rows `[n, C*p*p]`, `(c, y, x)`-flattened; a conv as one matrix where that costs
    /// no extra arithmetic (`p*p <= k*k`), else as `Patches`. Worth it on many rows: measured
    /// 1.6x faster SimB training at batch 32, but slower than a conv at batch 1.
    Unrolled,
    /// States as rows; convs as im2col (`Kernel::Patches`).
    Patches,
    /// States as columns `[C, n*p*p]` (channel-major, then state, then `(y, x)`), convs only:
    /// im2col gathers whole rows of the (small) transposed states, and the product with the
    /// kernel comes out in this layout, so the large patches are never transposed; a 1x1 conv
    /// is a plain matmul. For inference on a few states, where `Patches` gathered single floats
    /// and transposed both the patches and the product.
    Columns,
}

impl Form {
    /// A bias laid out for this form's outputs (see `Conv::form_bias`), shaped to broadcast.
    pub fn bias(self, b: Tensor<1>) -> Tensor<2> {
        match self {
            Form::Columns => b.unsqueeze_dim(1),
            Form::Unrolled | Form::Patches => b.unsqueeze(),
        }
    }
}

/// The linear part of a layer on flattened states (see `Form`).
#[derive(Clone)]
pub enum Kernel {
    /// One matmul: a linear layer, or an unrolled conv (see `Conv::flat`).
    Matrix(Tensor<2>),
    /// A conv on `p x p` states as one gather and one matmul (im2col), feature-major: the
    /// states are transposed to `[Cin*p*p, n]` (a zero row appended at `Cin*p*p` for taps in
    /// the padding), `index` picks whole rows in `(ci, ky, kx, oy, ox)` order, so the patches
    /// reshape for free to `[Cin*k*k, p*p*n]` and `w` is the kernel as `[Cout, Cin*k*k]`, the
    /// weight's own layout. Row gathers and their backward, row scatter-adds, are bulk copies
    /// and vector adds: gathering single columns of row-major states and scattering them back
    /// took 17 % of a SimB training step on burn-flex, these rows 4 %. On these tiny
    /// maps this beats the backend's conv, whose per-call overhead dominates (measured 1.3-2.6x
    /// per layer).
    Patches {
        index: Box<Tensor<1, Int>>,
        w: Tensor<2>,
        p: usize,
    },
    /// A conv on states as columns (`Form::Columns`): `w` is the kernel as `[Cout, k*k*Cin]`,
    /// in `(ky, kx, ci)` order; the gather index is kept by number of columns.
    Columns {
        w: Tensor<2>,
        k: usize,
        pad: usize,
        p: usize,
        index: IndexCache<usize>,
    },
}

/// Most states (rows) for which `Kernel::Patches` gathers single floats rather than rows.
const FEW_STATES: usize = 8;

impl Kernel {
    /// A stride-1, size-preserving conv kernel `[Cout, Cin, k, k]` on `p x p` states in `form`.
    pub fn conv(weight: &Tensor<4>, pad: usize, p: usize, form: Form) -> Kernel {
        let [cout, cin, k, _] = weight.dims();
        match form {
            Form::Unrolled if p * p <= k * k => return Kernel::Matrix(unrolled(weight, pad, p)),
            Form::Columns => {
                return Kernel::Columns {
                    w: weight
                        .clone()
                        .permute([0, 2, 3, 1])
                        .reshape([cout, k * k * cin]),
                    k,
                    pad,
                    p,
                    index: IndexCache::new(),
                }
            }
            Form::Unrolled | Form::Patches => {}
        }
        let pp = p * p;
        let zero = (cin * pp) as i64;
        let mut index = Vec::with_capacity(cin * k * k * pp);
        for ci in 0..cin {
            for ky in 0..k {
                for kx in 0..k {
                    for oy in 0..p {
                        for ox in 0..p {
                            index.push(match tap_source(oy, ox, ky, kx, pad, p) {
                                Some(i) => (ci * pp + i) as i64,
                                None => zero,
                            });
                        }
                    }
                }
            }
        }
        Kernel::Patches {
            index: Box::new(indices(index, &weight.device())),
            w: weight.clone().reshape([cout, cin * k * k]),
            p,
        }
    }

    pub fn apply(&self, x: Tensor<2>) -> Tensor<2> {
        match self {
            Kernel::Matrix(m) => x.matmul(m.clone()),
            Kernel::Patches { index, w, p } => {
                let [n, _] = x.dims();
                let [cout, ckk] = w.dims();
                let pp = p * p;
                let index = (**index).clone();
                let patches = if n <= FEW_STATES && !x.device().is_autodiff() {
                    // Gathering rows of n floats costs a copy call per row: for a few states,
                    // gathering single floats and transposing the patches once is cheaper.
                    let zero = Tensor::zeros([n, 1], &x.device());
                    Tensor::cat(vec![x, zero], 1).select(1, index).transpose()
                } else {
                    let zero = Tensor::zeros([1, n], &x.device());
                    Tensor::cat(vec![x.transpose(), zero], 0).select(0, index)
                }
                .reshape([ckk, pp * n]);
                w.clone()
                    .matmul(patches)
                    .reshape([cout * pp, n])
                    .transpose()
            }
            Kernel::Columns {
                w,
                k,
                pad,
                p,
                index,
            } => {
                let [cin, cols] = x.dims();
                let (k, pad, p) = (*k, *pad, *p);
                if k == 1 {
                    return w.clone().matmul(x);
                }
                let device = x.device();
                // The gather picks whole rows of the transposed states (bulk copies, not single
                // floats): patch row (state, oy, ox), column (ky, kx, ci), the order of `w`.
                let index = index.get(cols, &device, || {
                    let pp = p * p;
                    let mut index = Vec::with_capacity(k * k * cols);
                    for state in 0..cols / pp {
                        for oy in 0..p {
                            for ox in 0..p {
                                for ky in 0..k {
                                    for kx in 0..k {
                                        index.push(match tap_source(oy, ox, ky, kx, pad, p) {
                                            Some(i) => (state * pp + i) as i64,
                                            None => cols as i64,
                                        });
                                    }
                                }
                            }
                        }
                    }
                    index
                });
                let zero = Tensor::zeros([1, cin], &device);
                let patches = Tensor::cat(vec![x.transpose(), zero], 0)
                    .select(0, index)
                    .reshape([cols, k * k * cin]);
                w.clone().matmul(patches.transpose())
            }
        }
    }
}

/// Gather indices as the CPU backend reads them without a copy: it converts every other
/// integer type to pointer-sized ones on every gather.
pub fn indices(index: Vec<i64>, device: &Device) -> Tensor<1, Int> {
    let len = index.len();
    let data = TensorData::new(index, [len]);
    if cfg!(target_pointer_width = "32") {
        Tensor::from_data(data, (device, burn::tensor::DType::I32))
    } else {
        Tensor::from_data(data, device)
    }
}

/// `[n, C*p*p]` states as rows (`(c, y, x)`-flattened) to `[C, n*p*p]` columns (`Form::Columns`).
pub fn to_columns(x: Tensor<2>, c: usize) -> Tensor<2> {
    let [n, f] = x.dims();
    x.reshape([n, c, f / c])
        .swap_dims(0, 1)
        .reshape([c, n * f / c])
}

/// The inverse of `to_columns` for `n` states.
pub fn from_columns(x: Tensor<2>, n: usize) -> Tensor<2> {
    let [c, cols] = x.dims();
    x.reshape([c, n, cols / n])
        .swap_dims(0, 1)
        .reshape([n, c * cols / n])
}

/// `ReLU(kernel(x) + bias)` on flattened states; the bias is laid out to broadcast over the
/// output (`Form::bias`).
#[derive(Clone)]
pub struct FlatLayer {
    pub kernel: Kernel,
    pub bias: Tensor<2>,
}

impl FlatLayer {
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        relu(self.kernel.apply(x) + self.bias.clone())
    }
}

/// The layers one after another.
pub fn chain(layers: &[FlatLayer], mut x: Tensor<2>) -> Tensor<2> {
    for l in layers {
        x = l.forward(x);
    }
    x
}

/// Fully connected layer; the weight is kept as `[in, out]` so the forward is one matmul.
pub struct Lin {
    pub weight_t: Tensor<2>,
    pub bias: Tensor<1>,
}

impl Lin {
    pub fn new(din: usize, dout: usize, init: &mut Init, device: &Device) -> Self {
        let bound = 1.0 / (din as f32).sqrt();
        Lin {
            weight_t: leaf(tensor(init.uniform(din * dout, bound), [din, dout], device)),
            bias: leaf(tensor(init.uniform(dout, bound), [dout], device)),
        }
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let [din, dout] = self.weight_t.dims();
        let dims = x.dims();
        let rows: usize = dims[..D - 1].iter().product();
        let y = x
            .reshape([rows, din])
            .matmul(self.weight_t.clone())
            .add(self.bias.clone().unsqueeze::<2>());
        let mut out = dims;
        out[D - 1] = dout;
        y.reshape(out)
    }

    pub fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        v.linear_weight(&join(prefix, "weight"), &mut self.weight_t);
        v.tensor1(&join(prefix, "bias"), &mut self.bias, Kind::Param);
    }
}

/// BatchNorm2d (eps 1e-5, momentum 0.1, PyTorch semantics: the running variance is updated with
/// the unbiased batch variance). Running statistics change during a training forward, hence the
/// cells; mutexes, so that inference can share the backbone between threads.
pub struct Bn {
    pub weight: Tensor<1>,
    pub bias: Tensor<1>,
    pub running_mean: Mutex<Tensor<1>>,
    pub running_var: Mutex<Tensor<1>>,
}

pub const BN_EPS: f64 = 1e-5;
const BN_MOMENTUM: f64 = 0.1;

/// A running statistic; a thread that panicked while holding one left a whole tensor behind, so
/// a poisoned lock is still usable.
pub fn stat(m: &Mutex<Tensor<1>>) -> MutexGuard<'_, Tensor<1>> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Bn {
    pub fn new(c: usize, device: &Device) -> Self {
        Bn {
            weight: leaf(Tensor::ones([c], device)),
            bias: leaf(Tensor::zeros([c], device)),
            running_mean: Mutex::new(Tensor::zeros([c], device)),
            running_var: Mutex::new(Tensor::ones([c], device)),
        }
    }

    pub fn forward(&self, x: Tensor<4>, train: bool) -> Tensor<4> {
        let [n, c, h, w] = x.dims();
        if train {
            // The whole batch's count where replicas share one (see `batch_norm::BatchGroup`).
            #[cfg(feature = "native")]
            let count = super::batch_norm::batch_count(n * h * w) as f64;
            #[cfg(not(feature = "native"))]
            let count = (n * h * w) as f64;
            let (y, mean, var) = self.normalise_batch(x);
            let unbiased = var.mul_scalar(count / (count - 1.0).max(1.0));
            let (mut rm, mut rv) = (stat(&self.running_mean), stat(&self.running_var));
            *rm = rm.clone().mul_scalar(1.0 - BN_MOMENTUM) + mean.mul_scalar(BN_MOMENTUM);
            *rv = rv.clone().mul_scalar(1.0 - BN_MOMENTUM) + unbiased.mul_scalar(BN_MOMENTUM);
            y
        } else {
            let mean = stat(&self.running_mean).clone().detach();
            let var = stat(&self.running_var).clone().detach();
            let scale = self.weight.clone() * var.add_scalar(BN_EPS).sqrt().recip();
            let shift = self.bias.clone() - mean * scale.clone();
            x * scale.reshape([1, c, 1, 1]) + shift.reshape([1, c, 1, 1])
        }
    }

    /// `x` normalised with its own statistics, scaled and shifted; with the batch mean and
    /// biased variance (constants to autodiff). One differentiable operation, not a graph of
    /// reductions and broadcasts: the backward pass is its closed form.
    fn normalise_batch(&self, x: Tensor<4>) -> (Tensor<4>, Tensor<1>, Tensor<1>) {
        #[cfg(feature = "native")]
        if super::batch_norm::fused_on(&x.device()) {
            return super::batch_norm::batch_norm_train(x, self.weight.clone(), self.bias.clone());
        }
        let out = batch_norm_train(x, self.weight.clone(), self.bias.clone(), BN_EPS);
        (out.output, out.mean, out.variance)
    }

    pub fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        v.tensor1(&join(prefix, "weight"), &mut self.weight, Kind::Param);
        v.tensor1(&join(prefix, "bias"), &mut self.bias, Kind::Param);
        v.tensor1(
            &join(prefix, "running_mean"),
            self.running_mean
                .get_mut()
                .unwrap_or_else(PoisonError::into_inner),
            Kind::Buffer,
        );
        v.tensor1(
            &join(prefix, "running_var"),
            self.running_var
                .get_mut()
                .unwrap_or_else(PoisonError::into_inner),
            Kind::Buffer,
        );
    }
}

/// A stack of `conv + ReLU` layers, named with the official `nn.Sequential` indices
/// (0, 2, 4, ...: the ReLUs take the odd slots).
pub struct ConvRelu {
    pub layers: Vec<Conv>,
}

impl ConvRelu {
    /// The stack as layers on flattened `p x p` states (see `Conv::flat`).
    pub fn flat(&self, p: usize, form: Form) -> Vec<FlatLayer> {
        self.layers.iter().map(|c| c.flat(p, form)).collect()
    }

    pub fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        for (i, l) in self.layers.iter_mut().enumerate() {
            l.visit(&join(prefix, &(2 * i).to_string()), v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every flattened form of a conv computes what the backend's conv computes.
    #[test]
    fn flattened_convs_match_conv2d() {
        let device = Device::flex();
        let mut init = Init::new(3);
        for (n, cin, cout, k, pad, p) in [
            (3, 4, 5, 3, 1, 3),
            (2, 3, 4, 3, 1, 5),
            (4, 6, 2, 1, 0, 3),
            (1, 2, 3, 3, 1, 1),
        ] {
            let conv = Conv::new(cin, cout, k, 1, pad, &mut init, &device);
            let x = tensor(init.uniform(n * cin * p * p, 1.0), [n, cin, p, p], &device);
            let want = conv.forward(x.clone()).reshape([n, cout * p * p]);
            for form in [Form::Patches, Form::Unrolled, Form::Columns] {
                let flat = conv.flat(p, form);
                let rows = x.clone().reshape([n, cin * p * p]);
                let got = if form == Form::Columns {
                    let y = flat.kernel.apply(to_columns(rows, cin)) + flat.bias;
                    from_columns(y, n)
                } else {
                    flat.kernel.apply(rows) + flat.bias
                };
                let diff = (got - want.clone()).abs().max().into_scalar::<f32>();
                assert!(diff < 1e-5, "n{n} {cin}->{cout} k{k} p{p} {form:?}: {diff}");
            }
        }
    }

    /// The gather-and-matmul form of few-channel convs (inference) computes the backend's conv,
    /// with strides, paddings and sizes that leave pixels out.
    #[test]
    fn few_channel_convs_match_conv2d() {
        let device = Device::flex();
        let mut init = Init::new(5);
        for (n, cin, cout, k, stride, pad, h, w) in [
            (4, 3, 16, 7, 2, 3, 64, 64),
            (2, 3, 5, 7, 2, 3, 13, 10),
            (1, 1, 2, 3, 1, 1, 5, 4),
            (3, 4, 3, 3, 2, 0, 9, 8),
            (2, 2, 20, 5, 3, 2, 11, 7),
        ] {
            let conv = Conv::new(cin, cout, k, stride, pad, &mut init, &device);
            let x = tensor(init.uniform(n * cin * h * w, 1.0), [n, cin, h, w], &device);
            let want = conv2d(
                x.clone(),
                conv.weight.clone(),
                Some(conv.bias.clone()),
                conv.options(),
            );
            let got = conv.forward(x);
            assert_eq!(got.dims(), want.dims());
            let diff = (got - want).abs().max().into_scalar::<f32>();
            assert!(
                diff < 1e-5,
                "{cin}->{cout} k{k} s{stride} p{pad} {h}x{w}: {diff}"
            );
        }
    }
}

#[cfg(all(test, feature = "native"))]
mod batch_norm_tests {
    use super::*;

    fn vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// The one-operation training BatchNorm gives the composed formula's output, statistics and
    /// gradients (through an uneven loss, so every term of the backward counts), on every device
    /// that runs it.
    #[test]
    fn batch_norm_matches_the_composed_formula() {
        let devices = [
            Device::flex().autodiff(),
            #[cfg(feature = "tch")]
            Device::libtorch().autodiff(),
        ];
        for device in devices {
            batch_norm_matches_on(device);
        }
    }

    fn batch_norm_matches_on(device: Device) {
        let (n, c, h, w) = (3, 4, 5, 2);
        let len = n * c * h * w;
        let xs: Vec<f32> = (0..len)
            .map(|i| ((i * 37 % 101) as f32 / 17.0).sin() * 2.0 + 0.3)
            .collect();
        let ws: Vec<f32> = (0..len)
            .map(|i| ((i * 13 % 29) as f32 / 7.0).cos())
            .collect();
        let loss_weights = tensor(ws, [n, c, h, w], &device);
        let bn = || {
            let mut bn = Bn::new(c, &device);
            bn.weight = leaf(tensor(vec![0.5, 1.5, -0.7, 1.1], [c], &device));
            bn.bias = leaf(tensor(vec![0.1, -0.2, 0.3, 0.0], [c], &device));
            bn
        };
        let x = || tensor(xs.clone(), [n, c, h, w], &device).require_grad();

        let (bn1, x1) = (bn(), x());
        let y1 = bn1.forward(x1.clone(), true);
        let grads1 = (y1.clone() * loss_weights.clone()).sum().backward();

        let (bn2, x2) = (bn(), x());
        let mean = x2.clone().mean_dims(&[0, 2, 3]);
        let centered = x2.clone() - mean.clone();
        let var = centered.clone().powi_scalar(2).mean_dims(&[0, 2, 3]);
        let y2 = centered
            * var.clone().add_scalar(BN_EPS).sqrt().recip()
            * bn2.weight.clone().reshape([1, c, 1, 1])
            + bn2.bias.clone().reshape([1, c, 1, 1]);
        let grads2 = (y2.clone() * loss_weights).sum().backward();
        let count = (n * h * w) as f64;
        let running_var = var
            .reshape([c])
            .mul_scalar(count / (count - 1.0) * 0.1)
            .add_scalar(0.9);

        let checks = [
            ("y", max_diff(&vec(y1), &vec(y2))),
            (
                "running_mean",
                max_diff(
                    &vec(stat(&bn1.running_mean).clone()),
                    &vec(mean.reshape([c]).mul_scalar(0.1)),
                ),
            ),
            (
                "running_var",
                max_diff(&vec(stat(&bn1.running_var).clone()), &vec(running_var)),
            ),
            (
                "dx",
                max_diff(
                    &vec(x1.grad(&grads1).unwrap()),
                    &vec(x2.grad(&grads2).unwrap()),
                ),
            ),
            (
                "dweight",
                max_diff(
                    &vec(bn1.weight.grad(&grads1).unwrap()),
                    &vec(bn2.weight.grad(&grads2).unwrap()),
                ),
            ),
            (
                "dbias",
                max_diff(
                    &vec(bn1.bias.grad(&grads1).unwrap()),
                    &vec(bn2.bias.grad(&grads2).unwrap()),
                ),
            ),
        ];
        for (name, diff) in checks {
            assert!(diff < 1e-5, "{device:?}: {name} differs by {diff}");
        }
    }
}
