//! Adam exactly as `torch.optim.Adam` (L2 weight decay added to the gradient, bias-corrected
//! moments), over the model's named tensors so its state saves and resumes by name.

use std::collections::HashMap;

use burn::tensor::Gradients;
use burn::tensor::Tensor;

use crate::model::layers::{ParamFn, Params};
use crate::model::weights::HostTensor;
use crate::model::Rpin;

pub struct Adam {
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub weight_decay: f32,
    /// Number of steps taken (for bias correction).
    pub t: u64,
    /// First and second moments, flattened, keyed by official tensor name.
    pub m: HashMap<String, Tensor<1>>,
    pub v: HashMap<String, Tensor<1>>,
}

impl Adam {
    pub fn new(weight_decay: f32) -> Self {
        Adam {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay,
            t: 0,
            m: HashMap::new(),
            v: HashMap::new(),
        }
    }

    /// One update of every trainable tensor that received a gradient.
    pub fn step(&mut self, model: &mut Rpin, grads: &Gradients, lr: f32) {
        self.step_from(model, GradSource::Graph(grads), lr);
    }

    /// One update from gradients gathered by name (flattened, in the stored layout; see
    /// [`named_grads`]), as data-parallel training combines them.
    pub fn step_named(&mut self, model: &mut Rpin, grads: &HashMap<String, Tensor<1>>, lr: f32) {
        self.step_from(model, GradSource::Named(grads), lr);
    }

    fn step_from(&mut self, model: &mut Rpin, grads: GradSource<'_>, lr: f32) {
        self.t += 1;
        let mut u = Update {
            adam: self,
            grads,
            lr,
        };
        model.visit(&mut Params(&mut u));
    }

    /// Moments as host tensors, for checkpoints.
    pub fn export(&self) -> Vec<(String, HostTensor)> {
        let mut out = Vec::new();
        for (prefix, map) in [("adam_m", &self.m), ("adam_v", &self.v)] {
            let mut names: Vec<&String> = map.keys().collect();
            names.sort();
            for n in names {
                let t = &map[n];
                out.push((format!("{prefix}/{n}"), HostTensor::of(t)));
            }
        }
        out
    }

    /// Restores moments saved by [`Adam::export`] onto the inner (non-autodiff) device.
    pub fn import(&mut self, tensors: &HashMap<String, HostTensor>, device: &burn::tensor::Device) {
        for (name, t) in tensors {
            let make = || {
                Tensor::<1>::from_data(
                    burn::tensor::TensorData::new(t.data.clone(), [t.data.len()]),
                    device,
                )
            };
            if let Some(n) = name.strip_prefix("adam_m/") {
                self.m.insert(n.to_string(), make());
            } else if let Some(n) = name.strip_prefix("adam_v/") {
                self.v.insert(n.to_string(), make());
            }
        }
    }
}

enum GradSource<'a> {
    Graph(&'a Gradients),
    Named(&'a HashMap<String, Tensor<1>>),
}

struct Update<'a> {
    adam: &'a mut Adam,
    grads: GradSource<'a>,
    lr: f32,
}

impl ParamFn for Update<'_> {
    fn param<const D: usize>(&mut self, name: &str, t: &mut Tensor<D>) {
        let shape = t.dims();
        let n: usize = shape.iter().product();
        let g = match self.grads {
            GradSource::Graph(grads) => t.grad(grads).map(|g| g.reshape([n])),
            GradSource::Named(map) => map.get(name).cloned(),
        };
        let Some(mut g) = g else { return };
        let a = &mut *self.adam;
        let p = t.clone().inner().reshape([n]);
        if a.weight_decay > 0.0 {
            g = g + p.clone().mul_scalar(a.weight_decay);
        }
        let m = match a.m.remove(name) {
            Some(m) => m.mul_scalar(a.beta1) + g.clone().mul_scalar(1.0 - a.beta1),
            None => g.clone().mul_scalar(1.0 - a.beta1),
        };
        let v = match a.v.remove(name) {
            Some(v) => v.mul_scalar(a.beta2) + g.powi_scalar(2).mul_scalar(1.0 - a.beta2),
            None => g.powi_scalar(2).mul_scalar(1.0 - a.beta2),
        };
        let bc1 = 1.0 - a.beta1.powi(a.t as i32);
        let bc2 = 1.0 - a.beta2.powi(a.t as i32);
        let step = m.clone().mul_scalar(self.lr / bc1)
            / v.clone().div_scalar(bc2).sqrt().add_scalar(a.eps);
        let newp = (p - step).reshape(shape);
        *t = Tensor::autodiff(newp).require_grad();
        a.m.insert(name.to_string(), m);
        a.v.insert(name.to_string(), v);
    }
}

/// Every trainable tensor's gradient by name, flattened in the stored layout, on the inner
/// (non-autodiff) device.
pub fn named_grads(model: &mut Rpin, grads: &Gradients) -> HashMap<String, Tensor<1>> {
    struct Collect<'a> {
        grads: &'a Gradients,
        out: HashMap<String, Tensor<1>>,
    }
    impl ParamFn for Collect<'_> {
        fn param<const D: usize>(&mut self, name: &str, t: &mut Tensor<D>) {
            if let Some(g) = t.grad(self.grads) {
                let n = g.dims().iter().product::<usize>();
                self.out.insert(name.to_string(), g.reshape([n]));
            }
        }
    }
    let mut c = Collect {
        grads,
        out: HashMap::new(),
    };
    model.visit(&mut Params(&mut c));
    c.out
}

/// The official schedule: linear warmup, then cosine decay over `max_iters` (both in samples).
pub fn learning_rate(base: f64, warmup: u64, max_iters: u64, iteration: u64) -> f64 {
    if warmup > 0 && iteration <= warmup {
        base * iteration as f64 / warmup as f64
    } else {
        0.5 * base
            * (1.0 + (std::f64::consts::PI * iteration as f64 / max_iters.max(1) as f64).cos())
    }
}
