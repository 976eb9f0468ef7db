//! The rollout of a few states on the CPU in the browser, on plain `f32` slices.
//!
//! At one table the rollout's convs are matmuls of a few dozen columns between many small
//! backend ops, and on wasm's 4-wide SIMD a SimB step took 2.0 ms in Node against 0.55
//! natively. Here each conv of the interaction networks and the predictor is a small matmul
//! per kernel tap over the pixels that tap reads inside the map (on 3x3 states 40 % of an
//! im2col product is padding), and the elementwise parts are loops over the same buffers:
//! the formula of `PreparedNet::forward`, with float sums in another order.
//!
//! States are channels-last, `[state][y][x][channel]`, so the inner loop runs over output
//! channels with the weights contiguous: `HostConv` holds a kernel as `[ky][kx][cin][cout]`.

use burn::tensor::{Device, Tensor, TensorData};

/// A stride-1, size-preserving conv on `p x p` channels-last maps, without its bias.
#[derive(Clone, Debug)]
pub struct HostConv {
    /// `[ky][kx][cin][cout]`.
    w: Vec<f32>,
    cin: usize,
    cout: usize,
    k: usize,
    pad: usize,
}

/// A host copy of a tensor's values (a copy on the CPU backend, which is the only one this
/// module serves).
pub fn values<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.clone()
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 values")
}

/// Output channels and pixels computed together: 4 x 2 accumulators of 4 floats and the four
/// weights stay in the 16 registers that wasm engines give SIMD on x86, and each weight load
/// serves 2 pixels. Batch-1 SimB step in Node, in an interleaved round: 1.11 ms against 1.46
/// for 3 pixels at a time and 2.02 for the backend's ops; 4 pixels x 8 channels lost to 2 x 16
/// in all three rounds tried.
const COLS: usize = 16;
const ROWS: usize = 2;

impl HostConv {
    /// From a kernel `[Cout, Cin, k, k]` with the padding that keeps the size (`k = 2 pad + 1`);
    /// None unless `Cout` is a multiple of 4 (the SIMD width).
    pub fn new(weight: &Tensor<4>, pad: usize) -> Option<Self> {
        let [cout, cin, k, _] = weight.dims();
        if cout % 4 != 0 {
            return None;
        }
        let w = values(&weight.clone().permute([2, 3, 1, 0]));
        Some(HostConv {
            w,
            cin,
            cout,
            k,
            pad,
        })
    }

    /// Several kernels on the same input as one, their outputs side by side.
    pub fn side_by_side(parts: &[HostConv]) -> Self {
        let first = &parts[0];
        let (cin, k, pad) = (first.cin, first.k, first.pad);
        assert!(parts.iter().all(|c| (c.cin, c.k, c.pad) == (cin, k, pad)));
        let cout: usize = parts.iter().map(|c| c.cout).sum();
        let mut w = Vec::with_capacity(k * k * cin * cout);
        for row in 0..k * k * cin {
            for c in parts {
                w.extend_from_slice(&c.w[row * c.cout..(row + 1) * c.cout]);
            }
        }
        HostConv {
            w,
            cin,
            cout,
            k,
            pad,
        }
    }

    pub fn cout(&self) -> usize {
        self.cout
    }

    /// `x`: maps `[p][p][cin]` -> `[p][p][cout]` each. Tap by tap, a small matmul of the pixels
    /// the tap reads inside the map (never the padding) with the tap's `[cin][cout]` kernel,
    /// which stays in the L1 cache while every pixel goes through it.
    pub fn apply(&self, x: &[f32], p: usize) -> Vec<f32> {
        let (cin, cout, k) = (self.cin, self.cout, self.k);
        let n = x.len() / (p * p * cin);
        let mut y = vec![0.0; n * p * p * cout];
        let mut pixels = Vec::with_capacity(n * p * p);
        for ky in 0..k {
            for kx in 0..k {
                // (output pixel, input pixel) pairs of this tap.
                pixels.clear();
                for s in 0..n {
                    for oy in 0..p {
                        let Some(iy) = (oy + ky).checked_sub(self.pad).filter(|&y| y < p) else {
                            continue;
                        };
                        for ox in 0..p {
                            if let Some(ix) = (ox + kx).checked_sub(self.pad).filter(|&x| x < p) {
                                pixels.push(((s * p + oy) * p + ox, (s * p + iy) * p + ix));
                            }
                        }
                    }
                }
                let taps = &self.w[(ky * k + kx) * cin * cout..][..cin * cout];
                let mut c0 = 0;
                while c0 < cout {
                    if cout - c0 >= COLS {
                        tile::<ROWS, { COLS / 4 }>(x, taps, cin, cout, c0, &pixels, &mut y);
                        c0 += COLS;
                    } else {
                        tile::<1, 1>(x, taps, cin, cout, c0, &pixels, &mut y);
                        c0 += 4;
                    }
                }
            }
        }
        y
    }
}

/// `y[out][c0..c0 + 4 W] += x[in] . taps[..][c0..c0 + 4 W]` for `R` (output, input) pixel
/// pairs at a time (the rest of `pixels` one by one).
#[inline(always)]
fn tile<const R: usize, const W: usize>(
    x: &[f32],
    taps: &[f32],
    cin: usize,
    cout: usize,
    c0: usize,
    pixels: &[(usize, usize)],
    y: &mut [f32],
) {
    for group in pixels.chunks(R) {
        if group.len() < R {
            for one in group.chunks(1) {
                tile::<1, W>(x, taps, cin, cout, c0, one, y);
            }
            return;
        }
        let src: [&[f32]; R] = std::array::from_fn(|r| &x[group[r].1 * cin..][..cin]);
        let mut acc = [[F4::ZERO; W]; R];
        for ci in 0..cin {
            let row = &taps[ci * cout + c0..][..4 * W];
            let w: [F4; W] = std::array::from_fn(|j| F4::load(&row[4 * j..]));
            for (acc, src) in acc.iter_mut().zip(&src) {
                let v = F4::splat(src[ci]);
                for (a, w) in acc.iter_mut().zip(&w) {
                    *a = a.mul_add(*w, v);
                }
            }
        }
        for (acc, pair) in acc.iter().zip(group) {
            let out = &mut y[pair.0 * cout + c0..][..4 * W];
            for (j, a) in acc.iter().enumerate() {
                a.add_to(&mut out[4 * j..]);
            }
        }
    }
}

/// Four floats in one SIMD register where the build has wasm's SIMD128, in an array elsewhere
/// (the same arithmetic: one rounding per multiply and per add).
#[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
#[derive(Clone, Copy)]
struct F4(std::arch::wasm32::v128);

#[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
impl F4 {
    const ZERO: F4 = F4(std::arch::wasm32::f32x4(0.0, 0.0, 0.0, 0.0));

    #[inline(always)]
    fn splat(v: f32) -> F4 {
        F4(std::arch::wasm32::f32x4_splat(v))
    }

    /// The first four floats of `s`.
    #[inline(always)]
    fn load(s: &[f32]) -> F4 {
        let s = &s[..4];
        // SAFETY: `s` holds four floats; v128 loads need no alignment.
        F4(unsafe { std::arch::wasm32::v128_load(s.as_ptr().cast()) })
    }

    /// `self + a * b`.
    #[inline(always)]
    fn mul_add(self, a: F4, b: F4) -> F4 {
        use std::arch::wasm32::{f32x4_add, f32x4_mul};
        F4(f32x4_add(self.0, f32x4_mul(a.0, b.0)))
    }

    /// `s[..4] += self`.
    #[inline(always)]
    fn add_to(self, s: &mut [f32]) {
        let s = &mut s[..4];
        let sum = F4(std::arch::wasm32::f32x4_add(F4::load(s).0, self.0));
        // SAFETY: `s` holds four floats; v128 stores need no alignment.
        unsafe { std::arch::wasm32::v128_store(s.as_mut_ptr().cast(), sum.0) }
    }
}

#[cfg(not(all(target_arch = "wasm32", target_feature = "simd128")))]
#[derive(Clone, Copy)]
struct F4([f32; 4]);

#[cfg(not(all(target_arch = "wasm32", target_feature = "simd128")))]
impl F4 {
    const ZERO: F4 = F4([0.0; 4]);

    #[inline(always)]
    fn splat(v: f32) -> F4 {
        F4([v; 4])
    }

    #[inline(always)]
    fn load(s: &[f32]) -> F4 {
        F4(s[..4].try_into().expect("four floats"))
    }

    #[inline(always)]
    fn mul_add(self, a: F4, b: F4) -> F4 {
        F4(std::array::from_fn(|i| self.0[i] + a.0[i] * b.0[i]))
    }

    #[inline(always)]
    fn add_to(self, s: &mut [f32]) {
        for (o, a) in s[..4].iter_mut().zip(self.0) {
            *o += a;
        }
    }
}

/// `ReLU(conv(x) + b)`.
#[derive(Clone, Debug)]
pub struct HostLayer {
    pub conv: HostConv,
    pub bias: Vec<f32>,
}

impl HostLayer {
    pub fn new(weight: &Tensor<4>, bias: &Tensor<1>, pad: usize) -> Option<Self> {
        Some(HostLayer {
            conv: HostConv::new(weight, pad)?,
            bias: values(bias),
        })
    }

    pub fn apply(&self, x: &[f32], p: usize) -> Vec<f32> {
        let mut y = self.conv.apply(x, p);
        add_relu(&mut y, &self.bias);
        y
    }
}

/// The layers one after another.
pub fn chain(layers: &[HostLayer], mut x: Vec<f32>, p: usize) -> Vec<f32> {
    for l in layers {
        x = l.apply(&x, p);
    }
    x
}

/// `y = ReLU(y + bias)` per channel, channels-last.
pub fn add_relu(y: &mut [f32], bias: &[f32]) {
    for px in y.chunks_mut(bias.len()) {
        for (v, b) in px.iter_mut().zip(bias) {
            *v = relu(*v + b);
        }
    }
}

/// `max(v, 0)` as a compare (`f32::max` is a libm call in wasm, for its NaN rules).
#[inline(always)]
pub fn relu(v: f32) -> f32 {
    if v > 0.0 {
        v
    } else {
        0.0
    }
}

/// `a += b`.
pub fn add_into(a: &mut [f32], b: &[f32]) {
    for (a, b) in a.iter_mut().zip(b) {
        *a += b;
    }
}

/// `n` states as rows `[C][p*p]` (`(c, y, x)`-flattened) to channels-last `[p*p][C]`, or back
/// (`to_rows`).
pub fn relayout(src: &[f32], c: usize, pp: usize, to_rows: bool) -> Vec<f32> {
    let mut out = vec![0.0; src.len()];
    for (s, o) in src.chunks(c * pp).zip(out.chunks_mut(c * pp)) {
        for ch in 0..c {
            for q in 0..pp {
                let (row, host) = (ch * pp + q, q * c + ch);
                if to_rows {
                    o[row] = s[host];
                } else {
                    o[host] = s[row];
                }
            }
        }
    }
    out
}

/// Channels-last states as a `[states, C*p*p]` row tensor.
pub fn row_tensor(host: &[f32], c: usize, pp: usize, device: &Device) -> Tensor<2> {
    let rows = relayout(host, c, pp, true);
    let f = c * pp;
    Tensor::from_data(TensorData::new(rows, [host.len() / f, f]), device)
}
