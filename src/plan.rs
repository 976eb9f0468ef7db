//! Planning with the model (the paper's appendix, Table 4): on SimB, score 60 candidate
//! strikes (12 directions x 5 speeds) by the predicted rollout, execute the best one in the
//! simulator, and compare with a random policy.

use burn::tensor::Device;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::simb::{fill_batch, to_device, SimbSet};
use crate::model::Rpin;
use crate::sim::simb::{initial_state, simulate, video_seed, SimbConfig, SimbVideo};
use crate::sim::SimError;

/// The 60 candidate strikes of the cue ball (ball 0): 12 directions x speeds 2..6 px/frame.
pub fn candidate_actions() -> Vec<[f32; 2]> {
    let mut out = Vec::with_capacity(60);
    for d in 0..12 {
        let a = d as f32 * std::f32::consts::TAU / 12.0;
        for s in [2.0f32, 3.0, 4.0, 5.0, 6.0] {
            out.push([s * a.cos(), s * a.sin()]);
        }
    }
    out
}

fn strike(cfg: &SimbConfig, pos: &[[f32; 2]], v: [f32; 2]) -> Result<SimbVideo, SimError> {
    let mut vel = vec![[0.0f32; 2]; pos.len()];
    vel[0] = v;
    simulate(cfg, pos, &vel)
}

/// Mean ball distance in pixels between two configurations.
fn distance(a: &[[f32; 2]], b: &[[f32; 2]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)) as f64).sqrt())
        .sum::<f64>()
        / a.len().max(1) as f64
}

/// Balls other than the cue that were set moving within the first `steps` frames.
fn hit_all(traj: &[Vec<[f32; 2]>], steps: usize) -> bool {
    let start = &traj[0];
    let end = steps.min(traj.len() - 1);
    (1..start.len()).all(|b| {
        traj[..=end].iter().any(|f| {
            ((f[b][0] - start[b][0]).powi(2) + (f[b][1] - start[b][1]).powi(2)).sqrt() > 0.5
        })
    })
}

/// Predicted centres `[candidate][frame][ball]` for frames 0..=horizon: frames 0..k come from
/// the simulator (the model's input), the rest from the rollout.
fn predict_all(
    model: &Rpin,
    cfg: &SimbConfig,
    videos: Vec<SimbVideo>,
    horizon: usize,
    device: &Device,
) -> Result<Vec<Vec<Vec<[f32; 2]>>>, String> {
    let k = model.cfg.input_size;
    let o = cfg.radius.len();
    let steps = horizon + 1 - k;
    let set = SimbSet {
        cfg: cfg.clone(),
        videos,
    };
    let windows: Vec<(usize, usize)> = (0..set.videos.len()).map(|i| (i, 0)).collect();
    let mut out = Vec::new();
    for chunk in windows.chunks(30) {
        // Targets are not needed; fill_batch wants k + t frames, which the video has.
        let hb = fill_batch(&set, chunk, &[], k, 1, o);
        let (b, _) = to_device(&hb, device);
        let pred = model.forward(&b, steps, false, None)?;
        let p = pred
            .boxes
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .map_err(|e| format!("{e:?}"))?;
        for (i, &(v, _)) in chunk.iter().enumerate() {
            let mut traj: Vec<Vec<[f32; 2]>> = set.videos[v].positions[..k].to_vec();
            for s in 0..steps {
                traj.push(
                    (0..o)
                        .map(|j| {
                            let q = ((i * steps + s) * o + j) * 4;
                            [p[q] * cfg.width as f32, p[q + 1] * cfg.height as f32]
                        })
                        .collect(),
                );
            }
            out.push(traj);
        }
    }
    Ok(out)
}

pub struct PlanResult {
    pub tasks: usize,
    pub target_model: f64,
    pub target_random: f64,
    pub hit_model: f64,
    pub hit_random: f64,
}

/// Target State and Hitting on `tasks` random tables (3 balls, seeds from `seed`).
pub fn plan_simb(
    model: &Rpin,
    tasks: usize,
    seed: u64,
    device: &Device,
) -> Result<PlanResult, String> {
    let cfg = SimbConfig::with_balls(3);
    let cands = candidate_actions();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut tm, mut tr, mut hm, mut hr) = (0.0, 0.0, 0usize, 0usize);
    for task in 0..tasks {
        let (pos, _) =
            initial_state(&cfg, video_seed(seed, task as u64)).map_err(|e| e.to_string())?;
        let truth: Vec<SimbVideo> = cands
            .iter()
            .map(|&v| strike(&cfg, &pos, v))
            .collect::<Result<_, _>>()
            .map_err(|e| e.to_string())?;
        let pred = predict_all(model, &cfg, truth.clone(), 50, device)?;

        // Target state: the configuration 40 steps after a hidden strike.
        let hidden = rng.random_range(0..cands.len());
        let target = truth[hidden].positions[40].clone();
        let executed_score = |a: usize| -> f64 {
            (35..=45)
                .map(|t| distance(&truth[a].positions[t], &target))
                .fold(f64::INFINITY, f64::min)
        };
        let best = (0..cands.len())
            .min_by(|&a, &b| {
                distance(&pred[a][40], &target).total_cmp(&distance(&pred[b][40], &target))
            })
            .unwrap_or(0);
        tm += executed_score(best);
        tr += executed_score(rng.random_range(0..cands.len()));

        // Hitting: strike so that both other balls are hit within 50 steps.
        let chosen = (0..cands.len())
            .find(|&a| hit_all(&pred[a], 50))
            .unwrap_or_else(|| rng.random_range(0..cands.len()));
        hm += hit_all(&truth[chosen].positions, 50) as usize;
        hr += hit_all(&truth[rng.random_range(0..cands.len())].positions, 50) as usize;
        eprint!("\rplanning: {}/{tasks} tasks", task + 1);
    }
    eprintln!();
    let n = tasks.max(1) as f64;
    Ok(PlanResult {
        tasks,
        target_model: tm / n,
        target_random: tr / n,
        hit_model: hm as f64 / n * 100.0,
        hit_random: hr as f64 / n * 100.0,
    })
}

impl PlanResult {
    pub fn table(&self) -> String {
        format!(
            "SimB planning (paper Table 4 layout), {} tasks, 60 candidate strikes (12 directions x 5 speeds).\n\
             Target State: mean ball distance in px between the executed trajectory (best of steps 35-45) and the target; \
             Hitting: % of tasks where the executed strike hits both other balls within 50 steps.\n\n\
             | method | Target State (px, lower is better) | Hitting (%) |\n|---|---:|---:|\n\
             | random | {:.2} | {:.1} |\n| rpin | {:.2} | {:.1} |\n",
            self.tasks, self.target_random, self.hit_random, self.target_model, self.hit_model
        )
    }
}
