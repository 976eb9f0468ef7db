//! Stride-1 convolutions for training on burn-flex, as batched im2col and gemm in both
//! directions.
//!
//! burn-flex's conv runs one gemm per image and tile and packs the kernel for each; its
//! backward is a transposed conv and a conv with the output gradient as kernel. On the
//! hourglass's maps (32x32 down to 2x2, 64 images of a SimB batch of 16) that cost 1.5-5x
//! this (one thread, forward and backward: 57.0 -> 16.0 ms at 32x32 with 16 channels, 19.5 ->
//! 9.0 at 16x16 with 32). Here the patches of many images side by side,
//! `[k*k*Cin, images*H*W]`, meet the kernel in one product; the backward pass is two more
//! products on the same patches, rebuilt chunk by chunk instead of kept. Patch rows run
//! tap-major, `(ky, kx, ci)`, as in burn-flex's conv, so the forward pass sums in the same
//! order and gives the same floats, and the gradients round as before (the parity fixtures'
//! tolerances leave little room).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::ModuleOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex, TensorMetadata};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{DType, Shape, Tensor};
use std::cell::RefCell;

/// Columns of patches per product: enough for gemm to run near its peak, few enough that the
/// patches stay in cache.
const CHUNK_COLUMNS: usize = 4096;

#[backend_extension(Flex, Autodiff)]
pub trait FusedConv: Backend {
    /// `conv2d(x, weight)` with stride 1, no bias and `pad` zeros on every side.
    fn conv_stride1(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        pad: usize,
    ) -> FloatTensor<Self> {
        Self::conv2d(x, weight, None, options(pad))
    }

    /// `(dx, dweight)` of [`FusedConv::conv_stride1`] for the output gradient `dy`.
    fn conv_stride1_grad(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        pad: usize,
        dy: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        backend_grad::<Self>(x, weight, pad, dy)
    }
}

fn options(pad: usize) -> ConvOptions<2> {
    ConvOptions::new([1, 1], [pad, pad], [1, 1], 1)
}

/// `(dx, dweight)` by the backend's own conv backward.
fn backend_grad<B: Backend>(
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    pad: usize,
    dy: FloatTensor<B>,
) -> (FloatTensor<B>, FloatTensor<B>) {
    (
        B::conv2d_x_backward(x.clone(), weight.clone(), dy.clone(), options(pad)),
        B::conv2d_weight_backward(x, weight, dy, options(pad)),
    )
}

/// The sizes of one conv.
#[derive(Clone, Copy, Debug)]
struct Dims {
    n: usize,
    cin: usize,
    h: usize,
    w: usize,
    cout: usize,
    k: usize,
    pad: usize,
    oh: usize,
    ow: usize,
}

impl Dims {
    fn new(x: &Shape, weight: &Shape, pad: usize) -> Dims {
        let (h, w, k) = (x[2], x[3], weight[2]);
        Dims {
            n: x[0],
            cin: x[1],
            h,
            w,
            cout: weight[0],
            k,
            pad,
            oh: h + 2 * pad + 1 - k,
            ow: w + 2 * pad + 1 - k,
        }
    }

    /// Patch rows, `k*k*Cin`.
    fn rows(&self) -> usize {
        self.cin * self.k * self.k
    }

    /// Images per chunk of patches.
    fn images_per_chunk(&self) -> usize {
        (CHUNK_COLUMNS / (self.oh * self.ow)).clamp(1, self.n)
    }
}

thread_local! {
    /// Patches and their gradient, reused across calls: fresh buffers this size cost page
    /// faults on every call.
    static SCRATCH: RefCell<(Vec<f32>, Vec<f32>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// One output row of one patch row: `patches[at + x0 .. at + x1]` reads
/// `x[input .. input + x1 - x0]`, and the rest of `patches[at .. at + ow]` is padding. `input` is
/// `None` where the whole row is padding.
struct Segment {
    at: usize,
    x0: usize,
    x1: usize,
    input: Option<usize>,
}

/// Every output row of every patch row for the images `b0..b0 + m` (see [`im2col`]).
fn segments(d: &Dims, b0: usize, m: usize, mut f: impl FnMut(Segment)) {
    let (ohw, cols) = (d.oh * d.ow, m * d.oh * d.ow);
    for ci in 0..d.cin {
        for ky in 0..d.k {
            for kx in 0..d.k {
                let row = (ky * d.k + kx) * d.cin + ci;
                // Output columns whose input column is inside the map.
                let x0 = d.pad.saturating_sub(kx);
                let x1 = (d.w + d.pad).saturating_sub(kx).min(d.ow);
                for i in 0..m {
                    let image = ((b0 + i) * d.cin + ci) * d.h * d.w;
                    for oy in 0..d.oh {
                        let iy = (oy + ky).wrapping_sub(d.pad);
                        let inside = iy < d.h && x0 < x1;
                        f(Segment {
                            at: row * cols + i * ohw + oy * d.ow,
                            x0,
                            x1,
                            input: inside.then(|| image + iy * d.w + x0 + kx - d.pad),
                        });
                    }
                }
            }
        }
    }
}

/// `patches[(ky*k + kx)*cin + ci][i*oh*ow + oy*ow + ox] = x[b0 + i][ci][oy + ky - pad][ox + kx - pad]`
/// (0 outside the map) for the images `b0..b0 + m`.
fn im2col(x: &[f32], d: &Dims, b0: usize, m: usize, patches: &mut [f32]) {
    segments(d, b0, m, |s| {
        let dst = &mut patches[s.at..s.at + d.ow];
        match s.input {
            Some(src) => {
                dst[..s.x0].fill(0.0);
                dst[s.x1..].fill(0.0);
                dst[s.x0..s.x1].copy_from_slice(&x[src..src + (s.x1 - s.x0)]);
            }
            None => dst.fill(0.0),
        }
    });
}

/// The adjoint of [`im2col`]: adds each patch entry back into `dx` where it was read.
fn col2im(dpatches: &[f32], d: &Dims, b0: usize, m: usize, dx: &mut [f32]) {
    segments(d, b0, m, |s| {
        if let Some(start) = s.input {
            let src = &dpatches[s.at + s.x0..s.at + s.x1];
            for (o, v) in dx[start..start + (s.x1 - s.x0)].iter_mut().zip(src) {
                *o += v;
            }
        }
    });
}

/// `dst[m x n] = (accumulate ? dst : 0) + a[m x k] * b[k x n]`, each matrix given by its
/// (row, column) strides.
#[allow(clippy::too_many_arguments)]
fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    dst_strides: (isize, isize),
    accumulate: bool,
    a: &[f32],
    a_strides: (isize, isize),
    b: &[f32],
    b_strides: (isize, isize),
) {
    let parallelism = if rayon::current_num_threads() > 1 {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: every index the strides reach lies inside its slice (the callers' layouts are
    // dense row-major or column-major matrices of exactly these sizes).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            dst_strides.1,
            dst_strides.0,
            accumulate,
            a.as_ptr(),
            a_strides.1,
            a_strides.0,
            b.as_ptr(),
            b_strides.1,
            b_strides.0,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

fn tensor(v: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(burn::tensor::TensorData::new(v, shape))
}

/// The kernel `[Cout, Cin, k, k]` as `[Cout, (ky, kx, ci)]`, the patch rows' order.
fn tap_major(ws: &[f32], d: &Dims) -> Vec<f32> {
    let (kk, rows) = (d.k * d.k, d.rows());
    let mut out = vec![0f32; d.cout * rows];
    for co in 0..d.cout {
        for ci in 0..d.cin {
            for t in 0..kk {
                out[co * rows + t * d.cin + ci] = ws[(co * d.cin + ci) * kk + t];
            }
        }
    }
    out
}

fn forward(xs: &[f32], ws: &[f32], d: &Dims) -> Vec<f32> {
    let ws = &tap_major(ws, d);
    let (rows, ohw) = (d.rows(), d.oh * d.ow);
    let mut y = vec![0f32; d.n * d.cout * ohw];
    let per = d.images_per_chunk();
    SCRATCH.with(|s| {
        let (patches, out) = &mut *s.borrow_mut();
        patches.resize(rows * per * ohw, 0.0);
        out.resize(d.cout * per * ohw, 0.0);
        for b0 in (0..d.n).step_by(per) {
            let m = per.min(d.n - b0);
            let cols = m * ohw;
            im2col(xs, d, b0, m, patches);
            // out[co][i*ohw + p] = sum_r w[co][r] patches[r][i*ohw + p]
            matmul(
                (d.cout, cols, rows),
                out,
                (cols as isize, 1),
                false,
                ws,
                (rows as isize, 1),
                patches,
                (cols as isize, 1),
            );
            for i in 0..m {
                for co in 0..d.cout {
                    let dst = &mut y[((b0 + i) * d.cout + co) * ohw..][..ohw];
                    dst.copy_from_slice(&out[co * cols + i * ohw..][..ohw]);
                }
            }
        }
    });
    y
}

fn backward(xs: &[f32], ws: &[f32], dys: &[f32], d: &Dims) -> (Vec<f32>, Vec<f32>) {
    let ws = &tap_major(ws, d);
    let (rows, ohw) = (d.rows(), d.oh * d.ow);
    let mut dx = vec![0f32; d.n * d.cin * d.h * d.w];
    let mut dw_t = vec![0f32; rows * d.cout];
    let per = d.images_per_chunk();
    let mut gy = vec![0f32; d.cout * per * ohw];
    SCRATCH.with(|s| {
        let (patches, dpatches) = &mut *s.borrow_mut();
        patches.resize(rows * per * ohw, 0.0);
        dpatches.resize(rows * per * ohw, 0.0);
        for b0 in (0..d.n).step_by(per) {
            let m = per.min(d.n - b0);
            let cols = m * ohw;
            for i in 0..m {
                for co in 0..d.cout {
                    gy[co * cols + i * ohw..][..ohw]
                        .copy_from_slice(&dys[((b0 + i) * d.cout + co) * ohw..][..ohw]);
                }
            }
            im2col(xs, d, b0, m, patches);
            // dw[co][r] += sum_j gy[co][j] patches[r][j], stored transposed: with a
            // row-major `[Cout, k*k*Cin]` destination gemm ran at a fifth of the speed.
            matmul(
                (d.cout, rows, cols),
                &mut dw_t,
                (1, d.cout as isize),
                b0 > 0,
                &gy,
                (cols as isize, 1),
                patches,
                (1, cols as isize),
            );
            // dpatches[r][j] = sum_co w[co][r] gy[co][j]
            matmul(
                (rows, cols, d.cout),
                dpatches,
                (cols as isize, 1),
                false,
                ws,
                (1, rows as isize),
                &gy,
                (cols as isize, 1),
            );
            col2im(dpatches, d, b0, m, &mut dx);
        }
    });
    // dw_t[(t*cin + ci)*cout + co] -> dw[co][ci][t]
    let kk = d.k * d.k;
    let dw = (0..d.cout * rows)
        .map(|i| {
            let (co, ci, t) = (i / rows, (i / kk) % d.cin, i % kk);
            dw_t[(t * d.cin + ci) * d.cout + co]
        })
        .collect();
    (dx, dw)
}

impl FusedConv for Flex {
    fn conv_stride1(x: FlexTensor, weight: FlexTensor, pad: usize) -> FlexTensor {
        if x.dtype() != DType::F32 {
            return Self::conv2d(x, weight, None, options(pad));
        }
        let d = Dims::new(&x.shape(), &weight.shape(), pad);
        let (x, weight) = (x.to_contiguous(), weight.to_contiguous());
        let y = forward(x.storage(), weight.storage(), &d);
        tensor(y, vec![d.n, d.cout, d.oh, d.ow])
    }

    fn conv_stride1_grad(
        x: FlexTensor,
        weight: FlexTensor,
        pad: usize,
        dy: FlexTensor,
    ) -> (FlexTensor, FlexTensor) {
        if x.dtype() != DType::F32 {
            return backend_grad::<Self>(x, weight, pad, dy);
        }
        let d = Dims::new(&x.shape(), &weight.shape(), pad);
        let (x, weight, dy) = (
            x.to_contiguous(),
            weight.to_contiguous(),
            dy.to_contiguous(),
        );
        let (dx, dw) = backward(x.storage(), weight.storage(), dy.storage(), &d);
        (
            tensor(dx, vec![d.n, d.cin, d.h, d.w]),
            tensor(dw, vec![d.cout, d.cin, d.k, d.k]),
        )
    }
}

#[derive(Debug)]
struct ConvBackward;

#[derive(Clone, Debug)]
struct ConvSaved<B: Backend> {
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    pad: usize,
}

impl<B: FusedConv> Backward<B, 2> for ConvBackward {
    type State = ConvSaved<B>;

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dy = grads.consume::<B>(&ops.node);
        let s = ops.state;
        let (dx, dw) = B::conv_stride1_grad(s.x, s.weight, s.pad, dy);
        let [x_node, w_node] = ops.parents;
        if let Some(node) = x_node {
            grads.register::<B>(node.id, dx);
        }
        if let Some(node) = w_node {
            grads.register::<B>(node.id, dw);
        }
    }
}

impl<B: FusedConv, C: CheckpointStrategy> FusedConv for Autodiff<B, C> {
    fn conv_stride1(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        pad: usize,
    ) -> FloatTensor<Self> {
        let y = B::conv_stride1(x.primitive().clone(), weight.primitive().clone(), pad);
        match ConvBackward
            .prepare::<C>([x.node(), weight.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => prep.finish(
                ConvSaved {
                    x: x.into_primitive(),
                    weight: weight.into_primitive(),
                    pad,
                },
                y,
            ),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// `conv2d(x, weight)`, stride 1, no bias, `pad` zeros on every side, through
/// [`FusedConv`]. Only for burn-flex devices (see `batch_norm::is_flex`).
pub fn conv_stride1(x: Tensor<4>, weight: Tensor<4>, pad: usize) -> Tensor<4> {
    Tensor::from_dispatch(<Dispatch as FusedConv>::conv_stride1(
        x.into_dispatch(),
        weight.into_dispatch(),
        pad,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::module::conv2d;
    use burn::tensor::{Device, Distribution};

    fn max_diff(a: Tensor<4>, b: Tensor<4>) -> f32 {
        (a - b).abs().max().into_scalar::<f32>()
    }

    /// The fused conv's output and both gradients are burn's conv's, on maps with and without
    /// padding, odd sizes, and more images than one chunk of patches holds.
    #[test]
    fn fused_convs_match_burns_conv_and_its_gradients() {
        let device = Device::flex().autodiff();
        for (n, cin, h, w, cout, k, pad) in [
            (3, 5, 7, 6, 4, 3, 1),
            (2, 3, 5, 5, 2, 5, 2),
            (2, 4, 6, 5, 3, 3, 0),
            (20, 3, 16, 16, 5, 3, 1),
        ] {
            let x: Tensor<4> =
                Tensor::random([n, cin, h, w], Distribution::Default, &device).require_grad();
            let wt: Tensor<4> =
                Tensor::random([cout, cin, k, k], Distribution::Default, &device).require_grad();
            let probe: Tensor<4> = Tensor::random(
                [n, cout, h + 2 * pad + 1 - k, w + 2 * pad + 1 - k],
                Distribution::Default,
                &device,
            );
            let want = conv2d(x.clone(), wt.clone(), None, options(pad));
            let got = conv_stride1(x.clone(), wt.clone(), pad);
            let case = format!("n{n} {cin}->{cout} {h}x{w} k{k} pad{pad}");
            assert!(max_diff(got.clone(), want.clone()) < 1e-5, "{case}: output");
            let g_want = (want * probe.clone()).sum().backward();
            let g_got = (got * probe).sum().backward();
            let grad = |g, t: &Tensor<4>| Tensor::<4>::from_inner(t.grad(g).expect("gradient"));
            let (dx, dx_want) = (grad(&g_got, &x), grad(&g_want, &x));
            let (dw, dw_want) = (grad(&g_got, &wt), grad(&g_want, &wt));
            assert!(max_diff(dx, dx_want) < 1e-4, "{case}: input gradient");
            assert!(max_diff(dw, dw_want) < 1e-3, "{case}: weight gradient");
        }
    }
}
