//! PHYRE-W / PHYRE-C prediction errors (paper Table 2): the model rolls out 2T seconds from
//! the first frame of simulations on the fold's test tasks; errors as on SimB, against copying
//! the input frame (with one input frame there is no velocity for the other baselines).

use burn::tensor::Device;

use super::simb::Row;
use crate::data::phyre::{fill_batch, PhyreSet};
use crate::data::to_device;
use crate::model::Rpin;

/// Per-step error x1000 of the model and of copying the first frame, over `set`'s samples.
pub fn rows(
    model: &Rpin,
    set: &PhyreSet,
    horizon: usize,
    batch: usize,
    device: &Device,
    mut progress: impl FnMut(usize),
) -> Result<Vec<Row>, String> {
    let o = model.cfg.max_num_objs;
    let mut model_sum = vec![0.0; horizon];
    let mut copy_sum = vec![0.0; horizon];
    let mut n = 0usize;
    let samples: Vec<_> = set.samples.iter().collect();
    for chunk in samples.chunks(batch.max(1)) {
        let hb = fill_batch(chunk, horizon, o).map_err(|e| e.to_string())?;
        let (b, targets) = to_device(&hb, device);
        let out = model.forward(&b, horizon, false, None)?;
        let e = super::position_errors(&out.boxes, &targets.boxes, &hb.valid);
        // Copy last: the input boxes as normalised centres at every step.
        let mut copy = Vec::with_capacity(hb.targets.len());
        for bi in 0..hb.batch {
            for _ in 0..horizon {
                for oi in 0..o {
                    let k = (bi * o + oi) * 4;
                    let bx = &hb.boxes[k..k + 4];
                    copy.extend(crate::data::simb::xyxy_to_norm_xywh(
                        [bx[0], bx[1], bx[2], bx[3]],
                        hb.width as f32,
                        hb.height as f32,
                    ));
                }
            }
        }
        let c = super::centre_errors(&copy, &hb.targets, &hb.valid, hb.batch, horizon, o);
        for (es, cs) in e.iter().zip(&c) {
            for s in 0..horizon {
                model_sum[s] += es[s];
                copy_sum[s] += cs[s];
            }
        }
        n += chunk.len();
        progress(n);
    }
    let scale = |v: Vec<f64>| v.into_iter().map(|x| x / n.max(1) as f64 * 1e3).collect();
    Ok(vec![
        Row {
            method: "rpin".into(),
            per_step: scale(model_sum),
        },
        Row {
            method: "copy last".into(),
            per_step: scale(copy_sum),
        },
    ])
}

/// The paper's protocol on PHYRE: T = 5 seconds, errors on [0, T] and [T, 2T].
pub const SECONDS: usize = 5;

/// Table 2 for `model` on the first `tasks` test tasks of fold 0 (0: all 500) of `setup`,
/// simulating them once into `cache`.
#[cfg(feature = "native")]
pub fn table(
    model: &Rpin,
    setup: &str,
    tasks: usize,
    cache: &std::path::Path,
    batch: usize,
    device: &Device,
) -> Result<String, String> {
    use crate::data::phyre::{setup_label, GenSettings};
    use crate::io::{err, progress_bar};
    let t = SECONDS;
    let mut g = GenSettings::new(setup, "test", 2 * t + 1);
    g.max_tasks = tasks;
    std::fs::create_dir_all(cache).map_err(|e| err(cache, e))?;
    let path = cache.join(g.file_name());
    let bar = progress_bar(0, "simulating", "test tasks");
    let set = PhyreSet::load_or_generate(&path, &g, |d, n| {
        bar.set_length(n as u64);
        bar.set_position(d as u64)
    })
    .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    let total = set.samples.len();
    if total == 0 {
        return Err(format!("{}: no test samples to evaluate", path.display()));
    }
    let bar = progress_bar(total, "predicting", "samples");
    let rows = rows(model, &set, 2 * t, batch, device, |d| {
        bar.set_position(d as u64)
    })?;
    bar.finish_and_clear();
    let caption = format!(
        "{} fold 0: error x1000 of normalised box centres, {total} simulations ({:.0}% solved) \
         of the first {} test tasks, k=1, T={t} s, model '{}'",
        setup_label(setup),
        100.0 * set.solved_fraction(),
        if tasks == 0 { 500 } else { tasks },
        model.cfg.name
    );
    Ok(super::simb::table(&rows, t, &caption))
}
