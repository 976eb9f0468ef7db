//! Data-parallel training steps over several devices (`train --devices cpu:2`, `tch:2`,
//! `wgpu:0,wgpu:1`).
//!
//! The model is not a burn `Module` (its parameters carry the official names and layouts through
//! `Visitor`), so burn-train's `Learner` and its multi-device strategy cannot drive it; this is
//! the same scheme built on burn's pieces: one replica per device, each on its own thread, the
//! batch split between them, gradients moved to the main device (`Tensor::to_device`) and
//! combined there, Adam on the main device, parameters sent back. CPU replicas normalise with
//! the whole batch's BatchNorm statistics (a [`BatchGroup`]), so they train as one device would;
//! on other devices, as in the official trainer's `DataParallel`, BatchNorm normalises each
//! replica's part of the batch with that part's statistics, and the running statistics are
//! those of the main replica.

use std::collections::HashMap;
use std::sync::Arc;

use burn::tensor::{Device, Tensor};

use super::optim::named_grads;
use crate::data::{to_device, HostBatch};
use crate::model::batch_norm::BatchGroup;
use crate::model::layers::{ParamFn, Params};
use crate::model::loss::loss;
use crate::model::Rpin;

/// A replica beside the main model: its model, its (autodiff) device and, for CPU replicas, the
/// single-thread pool it computes in.
pub struct Replica {
    pub model: Rpin,
    pub device: Device,
    pool: Option<rayon::ThreadPool>,
}

/// What one replica's part of a step gives back.
pub struct PartResult {
    pub loss: f32,
    pub position: f32,
    pub samples: usize,
    pub grads: HashMap<String, Tensor<1>>,
}

impl Replica {
    /// `single_thread`: give the replica a one-thread pool of its own (CPU replicas share the
    /// cores instead of each spreading over all of them).
    pub fn new(model: Rpin, device: Device, single_thread: bool) -> Result<Self, String> {
        let pool = if single_thread {
            Some(single_thread_pool()?)
        } else {
            None
        };
        Ok(Replica {
            model,
            device,
            pool,
        })
    }
}

/// A pool of one thread, for a CPU replica's computation.
pub fn single_thread_pool() -> Result<rayon::ThreadPool, String> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| e.to_string())
}

/// Where a part sits in a step whose replicas share BatchNorm statistics: the group, the
/// part's index and the step's whole batch.
#[derive(Clone)]
struct Shared {
    group: Arc<BatchGroup>,
    index: usize,
    total: usize,
}

/// One part of a step on one model: forward, loss, backward, gradients by name.
fn part(
    model: &mut Rpin,
    device: &Device,
    pool: Option<&rayon::ThreadPool>,
    hb: &HostBatch,
    iteration: u64,
    t: usize,
    shared: Option<Shared>,
) -> Result<PartResult, String> {
    let run = |model: &mut Rpin| -> Result<PartResult, String> {
        let (batch, targets) = to_device(hb, device);
        let out = model.forward(&batch, t, true, None)?;
        let parts = loss(&model.cfg, &out, &targets, iteration, device)?;
        let l = super::scalar(parts.total.clone().detach());
        let position = super::scalar(parts.position.clone().detach());
        let grads = parts.total.backward();
        Ok(PartResult {
            loss: l,
            position,
            samples: hb.batch,
            grads: named_grads(model, &grads),
        })
    };
    let run = |model: &mut Rpin| match &shared {
        Some(sh) => sh.group.join(sh.index, hb.batch, sh.total, || run(model)),
        None => run(model),
    };
    match pool {
        Some(pool) => pool.install(|| run(model)),
        None => run(model),
    }
}

/// The main model, its device and its thread pool.
pub struct Main<'a> {
    pub model: &'a mut Rpin,
    pub device: &'a Device,
    pub pool: Option<&'a rayon::ThreadPool>,
}

/// Runs one step's parts in parallel (part 0 on the main model, part k on replica k-1) and
/// returns the batch-weighted mean loss, position loss and gradient on the main device.
pub fn parallel_grads(
    main: Main<'_>,
    replicas: &mut [Replica],
    parts: &[HostBatch],
    iteration: u64,
    t: usize,
) -> Result<(f32, f32, HashMap<String, Tensor<1>>), String> {
    let main_device = main.device.clone();
    let cpu = std::iter::once(main.device)
        .chain(replicas.iter().map(|r| &r.device))
        .all(crate::model::batch_norm::is_flex);
    let group = (cpu && parts.len() > 1).then(|| BatchGroup::new(parts.len()));
    let total = parts.iter().map(|p| p.batch).sum();
    let shared = |index| {
        group.as_ref().map(|g| Shared {
            group: g.clone(),
            index,
            total,
        })
    };
    let results: Vec<Result<PartResult, String>> = std::thread::scope(|s| {
        let first = shared(0);
        let mut handles = vec![s.spawn(move || {
            part(
                main.model,
                main.device,
                main.pool,
                &parts[0],
                iteration,
                t,
                first,
            )
        })];
        for (i, (r, hb)) in replicas.iter_mut().zip(&parts[1..]).enumerate() {
            let sh = shared(i + 1);
            handles.push(s.spawn(move || {
                part(
                    &mut r.model,
                    &r.device,
                    r.pool.as_ref(),
                    hb,
                    iteration,
                    t,
                    sh,
                )
            }));
        }
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|p| Err(format!("a replica panicked: {}", panic_message(&p))))
            })
            .collect()
    });
    let results = results.into_iter().collect::<Result<Vec<_>, _>>()?;
    combine(results, &main_device.inner())
}

/// One data-parallel training step: `hb` split over the main model and the replicas, their
/// gradients combined, Adam on the main model, the parameters sent back. Returns the loss and
/// the position loss.
pub fn step(
    main: Main<'_>,
    replicas: &mut [Replica],
    adam: &mut super::optim::Adam,
    hb: &HostBatch,
    lr: f32,
    iteration: u64,
    t: usize,
) -> Result<(f32, f32), String> {
    // One device is the case of no replicas: the whole batch is part 0.
    let split = hb.split(replicas.len() + 1);
    let Main {
        model,
        device,
        pool,
    } = main;
    let (l, position, grads) = parallel_grads(
        Main {
            model: &mut *model,
            device,
            pool,
        },
        replicas,
        &split,
        iteration,
        t,
    )?;
    adam.step_named(model, &grads, lr);
    broadcast(model, replicas);
    Ok((l, position))
}

/// Batch-weighted mean of the parts' losses and gradients, on `main`.
pub fn combine(
    results: Vec<PartResult>,
    main: &Device,
) -> Result<(f32, f32, HashMap<String, Tensor<1>>), String> {
    let total: usize = results.iter().map(|r| r.samples).sum();
    if total == 0 {
        return Err("empty batch".into());
    }
    let (mut l, mut p) = (0f32, 0f32);
    let mut grads: HashMap<String, Tensor<1>> = HashMap::new();
    for r in results {
        let w = r.samples as f32 / total as f32;
        l += w * r.loss;
        p += w * r.position;
        for (name, g) in r.grads {
            let g = g.to_device(main).mul_scalar(w);
            let sum = match grads.remove(&name) {
                Some(acc) => acc + g,
                None => g,
            };
            grads.insert(name, sum);
        }
    }
    Ok((l, p, grads))
}

/// Copies the main model's parameters into the replicas (fresh leaves on their devices).
pub fn broadcast(main: &mut Rpin, replicas: &mut [Replica]) {
    let mut c = Collect(HashMap::new());
    main.visit(&mut Params(&mut c));
    for r in replicas {
        let mut set = Set {
            params: &c.0,
            device: r.device.clone(),
        };
        r.model.visit(&mut Params(&mut set));
    }
}

/// Parameters (not BatchNorm statistics), flattened, by name.
struct Collect(HashMap<String, Tensor<1>>);

impl ParamFn for Collect {
    fn param<const D: usize>(&mut self, name: &str, t: &mut Tensor<D>) {
        let n = t.dims().iter().product::<usize>();
        self.0
            .insert(name.to_string(), t.clone().inner().reshape([n]));
    }
}

struct Set<'a> {
    params: &'a HashMap<String, Tensor<1>>,
    device: Device,
}

impl ParamFn for Set<'_> {
    fn param<const D: usize>(&mut self, name: &str, t: &mut Tensor<D>) {
        if let Some(p) = self.params.get(name) {
            let inner = self.device.clone().inner();
            let p = p.clone().to_device(&inner).reshape(t.dims());
            *t = Tensor::autodiff(p).require_grad();
        }
    }
}

pub fn panic_message(p: &Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}
