//! Training-mode BatchNorm as one autodiff node that holds its own inputs, on PyTorch's own
//! `native_batch_norm` kernels under LibTorch.
//!
//! The composed formula records a dozen broadcast reductions per BatchNorm, the largest cost of a
//! CPU training step; burn's `batch_norm_train` kernels are one node each way, and LibTorch's
//! fuse each direction into one kernel.
//!
//! CPU replicas of one step (threads of [`crate::train`]'s data parallelism) can join a
//! [`BatchGroup`]: their BatchNorms then exchange per-channel sums, forward and backward, and
//! normalise with the statistics of the whole batch, as one device would.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{
    backend_extension, Autodiff, Backend, BackendTypes, Dispatch, DispatchDevice, Flex, Scalar,
    TensorMetadata,
};
use burn::tensor::{Device, Shape, Tensor, TensorData};
use std::cell::RefCell;
use std::rc::Rc;
use std::sync::{Arc, Condvar, Mutex, PoisonError};

use super::layers::BN_EPS;

#[backend_extension(Flex, LibTorch: cfg(feature = "tch"), Autodiff)]
pub trait FusedBatchNorm: Backend {
    /// Normalises NCHW `x` with its own per-channel statistics, then scales and shifts:
    /// `(y, batch mean, biased batch variance)`, the last two of shape `[C]`.
    fn fused_batch_norm(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let (centered, mean, var) = own_statistics::<Self>(x);
        normalise::<Self>(centered, mean, var, weight, bias)
    }
}

/// `(x - mean, mean, biased variance)` of NCHW `x` per channel, the last two `[1, C, 1, 1]`.
fn own_statistics<B: Backend>(
    x: FloatTensor<B>,
) -> (FloatTensor<B>, FloatTensor<B>, FloatTensor<B>) {
    let channel_mean = |t| [0, 2, 3].into_iter().fold(t, B::float_mean_dim);
    let mean = channel_mean(x.clone());
    let centered = B::float_sub(x, mean.clone());
    let var = channel_mean(B::float_powi_scalar(centered.clone(), Scalar::from(2i64)));
    (centered, mean, var)
}

/// `(y, mean, var)` from `x - mean` and the `[1, C, 1, 1]` statistics, in PyTorch's order of
/// operations, `(x - mean) * invstd * weight + bias`: a ReLU follows every BatchNorm, and
/// rounding that differs from the official code's can push an activation that sits at zero to
/// the other side.
fn normalise<B: Backend>(
    centered: FloatTensor<B>,
    mean: FloatTensor<B>,
    var: FloatTensor<B>,
    weight: FloatTensor<B>,
    bias: FloatTensor<B>,
) -> (FloatTensor<B>, FloatTensor<B>, FloatTensor<B>) {
    let c = weight.shape()[0];
    let inv_std = B::float_recip(B::float_sqrt(B::float_add_scalar(
        var.clone(),
        Scalar::from(BN_EPS),
    )));
    let y = B::float_add(
        B::float_mul(
            B::float_mul(centered, inv_std),
            B::float_reshape(weight, Shape::new([1, c, 1, 1])),
        ),
        B::float_reshape(bias, Shape::new([1, c, 1, 1])),
    );
    (
        y,
        B::float_reshape(mean, Shape::new([c])),
        B::float_reshape(var, Shape::new([c])),
    )
}

/// What the backward pass of [`FusedBatchNorm::fused_batch_norm`] keeps from its forward pass.
#[derive(Clone, Debug)]
pub struct BnSaved<B: Backend> {
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    mean: FloatTensor<B>,
    var: FloatTensor<B>,
}

/// The backward pass of [`FusedBatchNorm::fused_batch_norm`] on an inner (non-autodiff) backend.
pub trait BatchNormGrad: Backend {
    /// `[dx, dweight, dbias]` for the output gradient `dy`.
    fn batch_norm_grad(dy: FloatTensor<Self>, saved: BnSaved<Self>) -> [FloatTensor<Self>; 3];
}

impl BatchNormGrad for Flex {
    fn batch_norm_grad(dy: FloatTensor<Self>, s: BnSaved<Self>) -> [FloatTensor<Self>; 3] {
        // The closed form on one device too: burn-flex's `batch_norm_train_backward` took 38 ms
        // on a [64, 32, 32, 32] map (one thread), this 4.5 ms.
        closed_form_grad(member().as_deref(), dy, s)
    }
}

impl FusedBatchNorm for Flex {
    fn fused_batch_norm(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let Some(member) = member() else {
            let (centered, mean, var) = own_statistics::<Self>(x);
            return normalise::<Self>(centered, mean, var, weight, bias);
        };
        // The whole batch's mean, then its biased variance about that mean: each replica sums
        // its part, the group adds the parts.
        let c = weight.shape()[0];
        let count = member.group_count(x.shape().num_elements() / c) as f64;
        let mean = member.total(channel_sum(x.clone()), 1.0);
        let mean = channel_tensor(mean.iter().map(|v| v / count), c);
        let centered = Self::float_sub(x, mean.clone());
        let squares = Self::float_powi_scalar(centered.clone(), Scalar::from(2i64));
        let var = member.total(channel_sum(squares), 1.0);
        let var = channel_tensor(var.iter().map(|v| v / count), c);
        normalise::<Self>(centered, mean, var, weight, bias)
    }
}

/// Per-channel sums of an NCHW tensor, on the host.
fn channel_sum(t: FlexTensor) -> Vec<f64> {
    host([0, 2, 3].into_iter().fold(t, Flex::float_sum_dim))
}

/// A tensor's values on the host, widened.
fn host(t: FlexTensor) -> Vec<f64> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap_or_default()
        .into_iter()
        .map(f64::from)
        .collect()
}

/// Host values as a `[1, C, 1, 1]` tensor.
fn channel_tensor(values: impl Iterator<Item = f64>, c: usize) -> FlexTensor {
    host_tensor(values, vec![1, c, 1, 1])
}

/// Host values as a float32 tensor of `shape`.
fn host_tensor(values: impl Iterator<Item = f64>, shape: Vec<usize>) -> FlexTensor {
    let v: Vec<f32> = values.map(|v| v as f32).collect();
    FlexTensor::from_data(TensorData::new(v, shape))
}

/// The closed-form backward pass of a BatchNorm, alone or synchronised as one replica of a
/// group (`member`). A replica's loss is its part's mean, `1 / w` times its share of the whole
/// batch's loss (`w` = its part of the batch), and the parameter gradients are combined as
/// `w`-weighted means; so the group adds `w`-weighted sums, and `dx` is the whole-batch
/// gradient scaled back by `1 / w`:
/// `dx = a * (dy - (S1 + (x - mean) * invstd^2 * S2) / n)` with `a = weight * invstd`, `S1`, `S2`
/// the batch's sums of `dy` and `dy * (x - mean)`, and `n` this part's count per channel.
fn closed_form_grad(member: Option<&Member>, dy: FlexTensor, s: BnSaved<Flex>) -> [FlexTensor; 3] {
    let c = s.weight.shape()[0];
    let n = (s.x.shape().num_elements() / c) as f64;
    let mean = Flex::float_reshape(s.mean, Shape::new([1, c, 1, 1]));
    let centered = Flex::float_sub(s.x, mean);
    let local_dbias = channel_sum(dy.clone());
    let local_dy_x = channel_sum(Flex::float_mul(dy.clone(), centered.clone()));
    let mut both = local_dbias.clone();
    both.extend_from_slice(&local_dy_x);
    let sums = match member {
        Some(m) => m.total(both, m.weight()),
        None => both,
    };
    let (s1, s2) = sums.split_at(c);
    let inv_std: Vec<f64> = host(s.var)
        .into_iter()
        .map(|v| 1.0 / (v + BN_EPS).sqrt())
        .collect();
    let weight = host(s.weight);
    let a: Vec<f64> = (0..c).map(|i| weight[i] * inv_std[i]).collect();
    let b = (0..c).map(|i| -a[i] * inv_std[i] * inv_std[i] * s2[i] / n);
    let offset = (0..c).map(|i| -a[i] * s1[i] / n);
    let dx = Flex::float_add(
        Flex::float_add(
            Flex::float_mul(dy, channel_tensor(a.iter().copied(), c)),
            Flex::float_mul(centered, channel_tensor(b, c)),
        ),
        channel_tensor(offset, c),
    );
    let dweight = local_dy_x.iter().zip(&inv_std).map(|(g, s)| g * s);
    [
        dx,
        host_tensor(dweight, vec![c]),
        host_tensor(local_dbias.into_iter(), vec![c]),
    ]
}

/// CPU replicas of one training step whose BatchNorms use the whole batch's statistics: each
/// replica's thread joins with [`BatchGroup::join`], and every BatchNorm, forward and backward,
/// adds the replicas' per-channel sums (in replica order, so every replica gets the same total).
pub struct BatchGroup {
    members: usize,
    round: Mutex<Round>,
    turn: Condvar,
}

#[derive(Default)]
struct Round {
    /// Each member's contribution to the current exchange: its sequence number and values.
    slots: Vec<Option<(u64, Vec<f64>)>>,
    arrived: usize,
    generation: u64,
    total: Arc<Vec<f64>>,
    /// Members that have left the step; an exchange waiting for one of them cannot complete.
    left: usize,
}

impl BatchGroup {
    pub fn new(members: usize) -> Arc<Self> {
        Arc::new(BatchGroup {
            members,
            round: Mutex::new(Round {
                slots: vec![None; members],
                ..Round::default()
            }),
            turn: Condvar::new(),
        })
    }

    /// Runs `f` on this thread as member `index`, holding `samples` of the step's `total`
    /// samples.
    pub fn join<R>(
        self: &Arc<Self>,
        index: usize,
        samples: usize,
        total: usize,
        f: impl FnOnce() -> R,
    ) -> R {
        let member = Member {
            group: self.clone(),
            index,
            samples,
            total,
            exchanges: RefCell::new(0),
        };
        let previous = MEMBER.with(|m| m.replace(Some(Rc::new(member))));
        // Leaves the group however `f` ends (an error or a panic included), so the others'
        // exchanges stop waiting for this member.
        struct Leave<'a>(&'a BatchGroup, Option<Rc<Member>>);
        impl Drop for Leave<'_> {
            fn drop(&mut self) {
                MEMBER.with(|m| *m.borrow_mut() = self.1.take());
                let mut r = self.0.round.lock().unwrap_or_else(PoisonError::into_inner);
                r.left += 1;
                self.0.turn.notify_all();
            }
        }
        let _leave = Leave(self, previous);
        f()
    }

    /// The sum of every member's `values`, once all have given theirs.
    fn exchange(&self, index: usize, sequence: u64, values: Vec<f64>) -> Arc<Vec<f64>> {
        let mut r = self.round.lock().unwrap_or_else(PoisonError::into_inner);
        r.slots[index] = Some((sequence, values));
        r.arrived += 1;
        if r.arrived == self.members {
            let slots: Vec<(u64, Vec<f64>)> = r.slots.iter_mut().filter_map(Option::take).collect();
            let same = slots
                .iter()
                .all(|(q, v)| *q == slots[0].0 && v.len() == slots[0].1.len());
            assert!(
                same,
                "replicas reached different BatchNorms (a replica's graph differs)"
            );
            let mut total = vec![0f64; slots[0].1.len()];
            for (_, v) in &slots {
                for (t, x) in total.iter_mut().zip(v) {
                    *t += x;
                }
            }
            r.total = Arc::new(total);
            r.arrived = 0;
            r.generation += 1;
            self.turn.notify_all();
            return r.total.clone();
        }
        let generation = r.generation;
        while r.generation == generation {
            assert!(
                r.left == 0,
                "a replica stopped before a BatchNorm the others reached"
            );
            r = self.turn.wait(r).unwrap_or_else(PoisonError::into_inner);
        }
        r.total.clone()
    }
}

/// This thread's place in a [`BatchGroup`].
struct Member {
    group: Arc<BatchGroup>,
    index: usize,
    samples: usize,
    total: usize,
    exchanges: RefCell<u64>,
}

impl Member {
    /// The group's sum of every member's `values * scale`.
    fn total(&self, values: Vec<f64>, scale: f64) -> Vec<f64> {
        let sequence = {
            let mut n = self.exchanges.borrow_mut();
            *n += 1;
            *n
        };
        let values = values.into_iter().map(|v| v * scale).collect();
        self.group
            .exchange(self.index, sequence, values)
            .as_ref()
            .clone()
    }

    /// This member's share of the step's samples.
    fn weight(&self) -> f64 {
        self.samples as f64 / self.total.max(1) as f64
    }

    /// The whole batch's count per channel, from this part's.
    fn group_count(&self, local: usize) -> usize {
        local / self.samples.max(1) * self.total
    }
}

thread_local! {
    static MEMBER: RefCell<Option<Rc<Member>>> = const { RefCell::new(None) };
}

fn member() -> Option<Rc<Member>> {
    MEMBER.with(|m| m.borrow().clone())
}

/// The whole batch's count per channel for a BatchNorm whose part has `local` values per
/// channel: `local` outside a [`BatchGroup`].
pub fn batch_count(local: usize) -> usize {
    member().map_or(local, |m| m.group_count(local))
}

#[cfg(feature = "tch")]
impl FusedBatchNorm for burn::backend::LibTorch {
    fn fused_batch_norm(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        use burn::backend::libtorch::TchTensor;
        let (y, mean, inv_std) = tch::Tensor::native_batch_norm(
            &x.tensor,
            Some(&weight.tensor),
            Some(&bias.tensor),
            None::<&tch::Tensor>,
            None::<&tch::Tensor>,
            true,
            0.0,
            BN_EPS,
        );
        let var = inv_std.pow_tensor_scalar(-2.0) - BN_EPS;
        (TchTensor::new(y), TchTensor::new(mean), TchTensor::new(var))
    }
}

#[cfg(feature = "tch")]
impl BatchNormGrad for burn::backend::LibTorch {
    // LibTorch exports no CPU kernel for the backward (its `native_batch_norm_backward` is not
    // in the C API), so this is the closed form, arranged as three passes over the data:
    // dx = w / std * (dy - mean(dy) - x_hat * mean(dy * x_hat)) = a * dy + b * x + c per channel.
    fn batch_norm_grad(dy: FloatTensor<Self>, s: BnSaved<Self>) -> [FloatTensor<Self>; 3] {
        use burn::backend::libtorch::TchTensor;
        let (dy, x, mean) = (dy.tensor, s.x.tensor, s.mean.tensor);
        let c = s.weight.tensor.size()[0];
        let per_channel = [1, c, 1, 1];
        let dims: &[i64] = &[0, 2, 3];
        let count = (x.numel() as i64 / c) as f64;
        let inv_std = (s.var.tensor + BN_EPS).rsqrt();
        let dbias = dy.sum_dim_intlist(dims, false, tch::Kind::Float);
        let dy_x = (&dy * &x).sum_dim_intlist(dims, false, tch::Kind::Float);
        let dweight = (dy_x - &mean * &dbias) * &inv_std;
        let a = &s.weight.tensor * &inv_std;
        let b = -(&a * &inv_std * &dweight) / count;
        let offset = (&a * (&mean * &inv_std * &dweight - &dbias)) / count;
        let mut dx = offset.view(per_channel).addcmul(&dy, &a.view(per_channel));
        let _ = dx.addcmul_(&x, &b.view(per_channel));
        [dx, dweight, dbias].map(TchTensor::new)
    }
}

#[derive(Debug)]
struct BatchNormBackward;

impl<B: FusedBatchNorm + BatchNormGrad> Backward<B, 3> for BatchNormBackward {
    type State = BnSaved<B>;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dy = grads.consume::<B>(&ops.node);
        let grad = B::batch_norm_grad(dy, ops.state);
        for (node, grad) in ops.parents.into_iter().zip(grad) {
            if let Some(node) = node {
                grads.register::<B>(node.id, grad);
            }
        }
    }
}

impl<B: FusedBatchNorm + BatchNormGrad, C: CheckpointStrategy> FusedBatchNorm for Autodiff<B, C> {
    fn fused_batch_norm(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let (y, mean, var) = B::fused_batch_norm(
            x.primitive().clone(),
            weight.primitive().clone(),
            bias.primitive().clone(),
        );
        let y = match BatchNormBackward
            .prepare::<C>([x.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let saved = BnSaved {
                    x: x.into_primitive(),
                    weight: weight.into_primitive(),
                    mean: mean.clone(),
                    var: var.clone(),
                };
                prep.finish(saved, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(y),
        };
        (y, constant::<B, C>(mean), constant::<B, C>(var))
    }
}

/// An inner-backend tensor as an autodiff tensor that no gradient flows through.
fn constant<B: Backend, C: CheckpointStrategy>(t: FloatTensor<B>) -> FloatTensor<Autodiff<B, C>> {
    <Autodiff<B, C> as BackendTypes>::FloatTensorPrimitive::new(t)
}

/// Whether `device` (with or without autodiff) is burn-flex, the CPU backend.
pub fn is_flex(device: &Device) -> bool {
    matches!(
        device.clone().inner().as_dispatch(),
        DispatchDevice::Flex(_)
    )
}

/// Whether `device` (with or without autodiff) runs [`batch_norm_train`].
pub fn fused_on(device: &Device) -> bool {
    match device.clone().inner().as_dispatch() {
        DispatchDevice::Flex(_) => true,
        #[cfg(feature = "tch")]
        DispatchDevice::LibTorch(_) => true,
        _ => false,
    }
}

/// Training-mode BatchNorm of NCHW `x`: `(y, batch mean, biased batch variance)`, the
/// statistics detached. Only for devices where [`fused_on`] holds.
pub fn batch_norm_train(
    x: Tensor<4>,
    weight: Tensor<1>,
    bias: Tensor<1>,
) -> (Tensor<4>, Tensor<1>, Tensor<1>) {
    let (y, mean, var) = <Dispatch as FusedBatchNorm>::fused_batch_norm(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
    );
    (
        Tensor::from_dispatch(y),
        Tensor::from_dispatch(mean),
        Tensor::from_dispatch(var),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Members add their parts in member order; one that leaves before an exchange the others
    /// reach makes them fail instead of waiting for it forever.
    #[test]
    fn a_group_adds_its_parts_and_fails_when_a_member_leaves() {
        let group = BatchGroup::new(2);
        let sums: Vec<Vec<f64>> = std::thread::scope(|s| {
            let h: Vec<_> = (0..2)
                .map(|i| {
                    let g = group.clone();
                    s.spawn(move || {
                        g.join(i, 1, 2, || {
                            let m = member().unwrap();
                            let a = m.total(vec![i as f64, 10.0], 1.0);
                            let b = m.total(vec![1.0], 0.5);
                            [a, b].concat()
                        })
                    })
                })
                .collect();
            h.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert_eq!(sums, vec![vec![1.0, 20.0, 1.0]; 2]);
        assert!(member().is_none(), "joining leaves no member behind");

        let group = BatchGroup::new(2);
        let outcome = std::thread::scope(|s| {
            let g = group.clone();
            let waiting =
                s.spawn(move || g.join(0, 1, 2, || member().unwrap().total(vec![1.0], 1.0)));
            let g = group.clone();
            s.spawn(move || g.join(1, 1, 2, || ())).join().unwrap();
            waiting.join()
        });
        let message = outcome.expect_err("the waiting member fails");
        let message = message
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| message.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        assert!(message.contains("stopped before a BatchNorm"), "{message}");
    }
}
