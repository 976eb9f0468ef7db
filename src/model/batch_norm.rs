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
use burn::backend::ops::ModuleOps;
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
        let g = Self::batch_norm_train_backward(s.x, s.weight, s.mean, s.var, BN_EPS, dy);
        [g.x_grad, g.gamma_grad, g.beta_grad]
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
