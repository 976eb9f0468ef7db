//! Training-mode BatchNorm as one autodiff node that holds its own inputs, on PyTorch's own
//! `native_batch_norm` kernels under LibTorch.
//!
//! The composed formula records a dozen broadcast reductions per BatchNorm, the largest cost of a
//! CPU training step; burn's `batch_norm_train` kernels are one node each way, and LibTorch's
//! fuse each direction into one kernel.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{
    backend_extension, Autodiff, Backend, BackendTypes, Dispatch, DispatchDevice, Flex, Scalar,
    TensorMetadata,
};
use burn::tensor::{Device, Shape, Tensor};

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
        // PyTorch's order of operations, `(x - mean) * invstd * weight + bias`: a ReLU follows
        // every BatchNorm, and rounding that differs from the official code's can push an
        // activation that sits at zero to the other side.
        let c = weight.shape()[0];
        let channel_mean = |t| [0, 2, 3].into_iter().fold(t, Self::float_mean_dim);
        let mean = channel_mean(x.clone());
        let centered = Self::float_sub(x, mean.clone());
        let var = channel_mean(Self::float_powi_scalar(
            centered.clone(),
            Scalar::from(2i64),
        ));
        let inv_std = Self::float_recip(Self::float_sqrt(Self::float_add_scalar(
            var.clone(),
            Scalar::from(BN_EPS),
        )));
        let y = Self::float_add(
            Self::float_mul(
                Self::float_mul(centered, inv_std),
                Self::float_reshape(weight, Shape::new([1, c, 1, 1])),
            ),
            Self::float_reshape(bias, Shape::new([1, c, 1, 1])),
        );
        (
            y,
            Self::float_reshape(mean, Shape::new([c])),
            Self::float_reshape(var, Shape::new([c])),
        )
    }

    /// The gradients `(dx, dweight, dbias)` of [`Self::fused_batch_norm`] for the output
    /// gradient `dy`.
    fn fused_batch_norm_backward(
        dy: FloatTensor<Self>,
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        var: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let g = Self::batch_norm_train_backward(x, weight, mean, var, BN_EPS, dy);
        (g.x_grad, g.gamma_grad, g.beta_grad)
    }
}

impl FusedBatchNorm for Flex {}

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

    // LibTorch exports no CPU kernel for the backward (its `native_batch_norm_backward` is not
    // in the C API), so this is the closed form, arranged as three passes over the data:
    // dx = w / std * (dy - mean(dy) - x_hat * mean(dy * x_hat)) = a * dy + b * x + c per channel.
    fn fused_batch_norm_backward(
        dy: FloatTensor<Self>,
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        var: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        use burn::backend::libtorch::TchTensor;
        let (dy, x, mean) = (dy.tensor, x.tensor, mean.tensor);
        let c = weight.tensor.size()[0];
        let per_channel = [1, c, 1, 1];
        let dims: &[i64] = &[0, 2, 3];
        let count = (x.numel() as i64 / c) as f64;
        let inv_std = (var.tensor + BN_EPS).rsqrt();
        let dbias = dy.sum_dim_intlist(dims, false, tch::Kind::Float);
        let dy_x = (&dy * &x).sum_dim_intlist(dims, false, tch::Kind::Float);
        let dweight = (dy_x - &mean * &dbias) * &inv_std;
        let a = &weight.tensor * &inv_std;
        let b = -(&a * &inv_std * &dweight) / count;
        let offset = (&a * (&mean * &inv_std * &dweight - &dbias)) / count;
        let mut dx = offset.view(per_channel).addcmul(&dy, &a.view(per_channel));
        let _ = dx.addcmul_(&x, &b.view(per_channel));
        (
            TchTensor::new(dx),
            TchTensor::new(dweight),
            TchTensor::new(dbias),
        )
    }
}

#[derive(Debug)]
struct BatchNormBackward;

impl<B: FusedBatchNorm> Backward<B, 3> for BatchNormBackward {
    /// `x`, weight, batch mean, batch variance.
    type State = (
        FloatTensor<B>,
        FloatTensor<B>,
        FloatTensor<B>,
        FloatTensor<B>,
    );

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let dy = grads.consume::<B>(&ops.node);
        let (x, weight, mean, var) = ops.state;
        let (dx, dweight, dbias) = B::fused_batch_norm_backward(dy, x, weight, mean, var);
        for (node, grad) in [(node_x, dx), (node_weight, dweight), (node_bias, dbias)] {
            if let Some(node) = node {
                grads.register::<B>(node.id, grad);
            }
        }
    }
}

impl<B: FusedBatchNorm, C: CheckpointStrategy> FusedBatchNorm for Autodiff<B, C> {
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
            OpsKind::Tracked(prep) => prep.finish(
                (
                    x.into_primitive(),
                    weight.into_primitive(),
                    mean.clone(),
                    var.clone(),
                ),
                y,
            ),
            OpsKind::UnTracked(prep) => prep.finish(y),
        };
        (y, constant::<B, C>(mean), constant::<B, C>(var))
    }

    // Only the inner backend's backward is called (by `BatchNormBackward`); this is the same
    // computation on constants, for completeness of the trait.
    fn fused_batch_norm_backward(
        dy: FloatTensor<Self>,
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        var: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let (dx, dweight, dbias) = B::fused_batch_norm_backward(
            dy.into_primitive(),
            x.into_primitive(),
            weight.into_primitive(),
            mean.into_primitive(),
            var.into_primitive(),
        );
        (
            constant::<B, C>(dx),
            constant::<B, C>(dweight),
            constant::<B, C>(dbias),
        )
    }
}

/// An inner-backend tensor as an autodiff tensor that no gradient flows through.
fn constant<B: Backend, C: CheckpointStrategy>(t: FloatTensor<B>) -> FloatTensor<Autodiff<B, C>> {
    <Autodiff<B, C> as BackendTypes>::FloatTensorPrimitive::new(t)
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
