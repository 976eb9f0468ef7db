//! ReLU units of the rollout head whose pre-activation lies within float32 rounding of the kink.
//!
//! Two float32 backends that sum a layer's terms in different orders can put such a unit on
//! opposite sides of zero: the forward differs by rounding only, but the unit's derivative is
//! 0 on one and 1 on the other, and through the rollout that one unit can move whole gradient
//! tensors by a percent. A [`probe`] records these units during a training forward and can make
//! chosen ones take the other side, so a gradient check can tell such a rounding decision from
//! a wrong backward pass. Outside a probe (and off autodiff devices) [`relu`] is burn's; builds
//! without autodiff (the page) have only burn's.

#[cfg(feature = "native")]
pub use probing::{probe, relu, weigh, Kink, RELATIVE_TOLERANCE};

/// Without autodiff there is no derivative to probe.
#[cfg(not(feature = "native"))]
pub use burn::tensor::activation::relu;

#[cfg(feature = "native")]
mod probing {
    use std::cell::RefCell;
    use std::collections::HashSet;

    use burn::tensor::activation;
    use burn::tensor::{Gradients, Tensor, TensorData};

    /// A unit's pre-activation is ambiguous when within this fraction of its tensor's largest
    /// magnitude: float32 sums of the head's few thousand terms round at about that level.
    pub const RELATIVE_TOLERANCE: f32 = 1e-5;

    /// One ReLU unit near its kink: the `call`-th head ReLU since the probe began, element `index`.
    #[derive(Clone, Copy, Debug, PartialEq)]
    pub struct Kink {
        pub call: usize,
        pub index: usize,
        pub pre: f32,
        /// The tensor's largest magnitude, for scale.
        pub scale: f32,
        /// The loss's gradient at the unit's output (see [`weigh`]): what taking the
        /// other side lets through or holds back.
        pub upstream: Option<f32>,
    }

    struct Probe {
        call: usize,
        found: Vec<Kink>,
        /// Per head ReLU call with kinks: a zero leaf added to its output, whose gradient is the
        /// loss's gradient at that output.
        taps: Vec<(usize, Tensor<1>)>,
        flip: HashSet<(usize, usize)>,
    }

    thread_local! {
        static PROBE: RefCell<Option<Probe>> = const { RefCell::new(None) };
    }

    /// Runs `f` with the head's ReLUs probed: returns its result and the units found near their
    /// kink, in call order. Units listed in `flip` (by `call`, `index`) take the other side.
    pub fn probe<R>(flip: &[(usize, usize)], f: impl FnOnce() -> R) -> (R, Vec<Kink>) {
        PROBE.with(|p| {
            *p.borrow_mut() = Some(Probe {
                call: 0,
                found: Vec::new(),
                taps: Vec::new(),
                flip: flip.iter().copied().collect(),
            })
        });
        // Taken back even if `f` panics, so a later forward is not probed.
        struct Reset;
        impl Drop for Reset {
            fn drop(&mut self) {
                PROBE.with(|p| p.borrow_mut().take());
            }
        }
        let reset = Reset;
        let r = f();
        let found = PROBE.with(|p| p.borrow_mut().take().map(|p| p.found).unwrap_or_default());
        drop(reset);
        (r, found)
    }

    /// Inside a [`probe`], after a backward of the probed forward: records, for every unit not yet
    /// weighed, the loss's gradient at its output.
    pub fn weigh(grads: &Gradients) {
        PROBE.with(|p| {
            let mut p = p.borrow_mut();
            let Some(p) = p.as_mut() else { return };
            for (call, tap) in &p.taps {
                let Some(g) = tap.grad(grads) else { continue };
                let g: Vec<f32> = g
                    .into_data()
                    .convert::<f32>()
                    .try_into_vec::<f32>()
                    .unwrap_or_default();
                for k in p.found.iter_mut() {
                    if k.call == *call && k.upstream.is_none() {
                        k.upstream = g.get(k.index).copied();
                    }
                }
            }
        })
    }

    /// The head's ReLU: burn's, except inside a [`probe`] on an autodiff device, where the value
    /// is the same and the derivative is the probe's.
    pub fn relu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
        let probed = PROBE.with(|p| p.borrow().is_some());
        if !probed || !x.device().is_autodiff() {
            return activation::relu(x);
        }
        let dims = x.dims();
        let values: Vec<f32> = x
            .clone()
            .detach()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap_or_default();
        let scale = values.iter().fold(0f32, |m, v| m.max(v.abs()));
        let mut mask: Vec<f32> = values.iter().map(|&v| f32::from(v > 0.0)).collect();
        let device = x.device();
        let tap = PROBE.with(|p| {
            let mut p = p.borrow_mut();
            let p = p.as_mut()?;
            let call = p.call;
            p.call += 1;
            let before = p.found.len();
            for (index, &pre) in values.iter().enumerate() {
                // An exact zero is a sum of zeros (a masked pair, a zero input), not rounding.
                if pre != 0.0 && pre.abs() <= RELATIVE_TOLERANCE * scale {
                    p.found.push(Kink {
                        call,
                        index,
                        pre,
                        scale,
                        upstream: None,
                    });
                    if p.flip.contains(&(call, index)) {
                        mask[index] = 1.0 - mask[index];
                    }
                }
            }
            (p.found.len() > before).then(|| {
                let tap = Tensor::<1>::zeros([values.len()], &device).require_grad();
                p.taps.push((call, tap.clone()));
                tap
            })
        });
        let mask = Tensor::from_data(TensorData::new(mask, dims), &device);
        // The value is relu(x) exactly (x - x and the tap are 0); the gradient is the mask.
        let y = activation::relu(x.clone()).detach() + (x.clone() - x.detach()) * mask;
        match tap {
            Some(t) => y + t.reshape(dims),
            None => y,
        }
    }
}

// Needs autodiff, which only the native build enables.
#[cfg(all(test, feature = "native"))]
mod tests {
    use super::*;
    use burn::tensor::Device;
    use burn::tensor::{Tensor, TensorData};

    /// `sum(w * relu(x))`'s gradient with respect to `x`, and what the probe found.
    fn gradient(flip: Option<&[(usize, usize)]>) -> (Vec<f32>, Vec<f32>, Vec<Kink>) {
        let device = Device::flex().autodiff();
        let x =
            Tensor::<1>::from_data(TensorData::new(vec![2.0f32, 1e-6, -3.0, 0.0], [4]), &device)
                .require_grad();
        let w = Tensor::<1>::from_data(TensorData::new(vec![0.5f32, 0.25, 4.0, 8.0], [4]), &device);
        let run = || {
            let y = relu(x.clone());
            let g = (y.clone() * w.clone()).sum().backward();
            weigh(&g);
            (y, g)
        };
        let ((y, g), kinks) = match flip {
            Some(f) => probe(f, run),
            None => (run(), Vec::new()),
        };
        let v = |t: Tensor<1>| {
            t.into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .unwrap()
        };
        (v(y.detach()), v(x.grad(&g).unwrap()), kinks)
    }

    #[test]
    fn a_probe_finds_the_unit_near_its_kink_and_flips_only_its_derivative() {
        let (y0, g0, none) = gradient(None);
        assert_eq!(y0, vec![2.0, 1e-6, 0.0, 0.0]);
        assert_eq!(g0, vec![0.5, 0.25, 0.0, 0.0]);
        assert!(none.is_empty());

        // Probed without flips: burn's derivative; the unit at 1e-6 (below 1e-5 x 3) is found,
        // the exact zero is not, and its gradient at the output is its weight.
        let (y1, g1, kinks) = gradient(Some(&[]));
        assert_eq!((y1, g1), (y0.clone(), g0));
        assert_eq!(kinks.len(), 1);
        assert_eq!(
            (kinks[0].call, kinks[0].index, kinks[0].upstream),
            (0, 1, Some(0.25))
        );

        // Flipped: the same values, and that unit's derivative 0.
        let (y2, g2, _) = gradient(Some(&[(0, 1)]));
        assert_eq!(y2, y0);
        assert_eq!(g2, vec![0.5, 0.0, 0.0, 0.0]);
    }
}
