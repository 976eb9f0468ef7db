//! Planning with the model (the paper's appendix, Table 4): on SimB, score 60 candidate
//! strikes (12 directions x 5 speeds) by the predicted rollout, execute the best one in the
//! simulator, and compare with a random policy.

use burn::tensor::Device;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::simb::{fill_batch, norm_centre_to_px, SimbSet};
use crate::data::to_device;
use crate::model::Rpin;
use crate::sim::phyre::{Action, PhyreTask, Status, UserBall};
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

fn strike(
    cfg: &SimbConfig,
    pos: &[[f32; 2]],
    cue: usize,
    v: [f32; 2],
) -> Result<SimbVideo, SimError> {
    let mut vel = vec![[0.0f32; 2]; pos.len()];
    vel[cue] = v;
    simulate(cfg, pos, &vel)
}

/// Mean distance in pixels of the listed balls from their targets.
fn distance(state: &[[f32; 2]], target: &[(usize, [f32; 2])]) -> f64 {
    target
        .iter()
        .map(|&(b, q)| {
            let p = state[b];
            (((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)) as f64).sqrt()
        })
        .sum::<f64>()
        / target.len().max(1) as f64
}

/// How far the least-moved ball other than the cue got from its start (px) within the first
/// `steps` frames: positive for every strike that hits them all, 0 for one that misses one.
fn least_push(traj: &[Vec<[f32; 2]>], cue: usize, steps: usize) -> f32 {
    let start = &traj[0];
    let end = steps.min(traj.len() - 1);
    (0..start.len())
        .filter(|&b| b != cue)
        .map(|b| {
            traj[..=end]
                .iter()
                .map(|f| ((f[b][0] - start[b][0]).powi(2) + (f[b][1] - start[b][1]).powi(2)).sqrt())
                .fold(0.0, f32::max)
        })
        .fold(f32::INFINITY, f32::min)
}

/// Every ball other than the cue was set moving (more than half a pixel) within `steps` frames.
fn hits_all(traj: &[Vec<[f32; 2]>], cue: usize, steps: usize) -> bool {
    least_push(traj, cue, steps) > 0.5
}

/// Frames the planner predicts (frame 0 = the strike).
pub const SHOT_HORIZON: usize = 50;
/// Candidates per forward pass when planning a whole table at once.
const SHOT_BATCH: usize = 30;
/// An executed Target State shot succeeds within this distance (px, one ball diameter).
pub const TARGET_REACHED_PX: f64 = 4.0;

/// The paper's billiard goals (Table 4). As JSON: `{"kind": "hitting", "within": 50}` or
/// `{"kind": "target", "at": [[1, [x, y]]], "step": 40}`.
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum ShotGoal {
    /// Set every ball other than the cue moving within `within` frames.
    Hitting { within: usize },
    /// The listed balls (index, pixels) where they should be at frame `step`; the executed
    /// shot is judged by its closest frame within 5 of `step`, as the paper does.
    Target {
        at: Vec<(usize, [f32; 2])>,
        step: usize,
    },
}

impl ShotGoal {
    /// Whether `goal` can be asked of a table of `balls` balls (the step within the horizon).
    pub fn check(&self, balls: usize) -> Result<(), String> {
        match self {
            ShotGoal::Hitting { within } if (1..=SHOT_HORIZON).contains(within) => Ok(()),
            ShotGoal::Hitting { within } => Err(format!(
                "hitting within {within} frames: it must be 1 to {SHOT_HORIZON}"
            )),
            ShotGoal::Target { at, step } => {
                if !(1..=SHOT_HORIZON).contains(step) {
                    return Err(format!(
                        "target step {step}: it must be 1 to {SHOT_HORIZON}"
                    ));
                }
                if at.is_empty() {
                    return Err("a target needs at least one ball".into());
                }
                match at
                    .iter()
                    .find(|(b, q)| *b >= balls || !q.iter().all(|v| v.is_finite()))
                {
                    Some((b, q)) => Err(format!("target ball {b} at {q:?} is not on the table")),
                    None => Ok(()),
                }
            }
        }
    }
}

/// What an executed shot did in the simulator.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ShotOutcome {
    pub candidate: usize,
    pub strike: [f32; 2],
    /// Hitting: the least-moved other ball's largest displacement (px); Target State: the
    /// executed distance from the target (px).
    pub measure: f64,
    pub success: bool,
}

/// Plans one strike of the cue ball on one table: simulates the 60 candidate strikes, predicts
/// each one's rollout from its first k frames (a batch at a time, so a caller can show
/// progress), and ranks them for a goal.
pub struct ShotPlanner {
    cfg: SimbConfig,
    cue: usize,
    strikes: Vec<[f32; 2]>,
    truth: Vec<SimbVideo>,
    /// Centres `[candidate][frame][ball]` for frames 0..=SHOT_HORIZON: frames 0..k from the
    /// simulator (the model's input), the rest from the rollout.
    predicted: Vec<Vec<Vec<[f32; 2]>>>,
}

impl ShotPlanner {
    pub fn new(cfg: &SimbConfig, start: &[[f32; 2]], cue: usize) -> Result<Self, SimError> {
        if cue >= start.len() {
            return Err(SimError::BadArgument(format!(
                "cue ball {cue} of {} balls",
                start.len()
            )));
        }
        let mut cfg = cfg.clone();
        cfg.frames = cfg.frames.max(SHOT_HORIZON + 6);
        let strikes = candidate_actions();
        let truth = strikes
            .iter()
            .map(|&v| strike(&cfg, start, cue, v))
            .collect::<Result<_, _>>()?;
        Ok(ShotPlanner {
            cfg,
            cue,
            strikes,
            truth,
            predicted: Vec::new(),
        })
    }

    pub fn strikes(&self) -> &[[f32; 2]] {
        &self.strikes
    }

    pub fn done(&self) -> bool {
        self.predicted.len() == self.strikes.len()
    }

    /// Predicts the next `batch` candidates' rollouts; returns how many are predicted.
    pub fn predict_next(
        &mut self,
        model: &Rpin,
        batch: usize,
        device: &Device,
    ) -> Result<usize, String> {
        let (from, k) = (self.predicted.len(), model.cfg.input_size);
        let to = (from + batch.max(1)).min(self.strikes.len());
        if from == to {
            return Ok(to);
        }
        if k > SHOT_HORIZON {
            return Err(format!("the model reads {k} frames, more than the horizon"));
        }
        let o = self.cfg.radius.len();
        let steps = SHOT_HORIZON + 1 - k;
        let set = SimbSet {
            cfg: self.cfg.clone(),
            videos: self.truth[from..to].to_vec(),
        };
        let windows: Vec<(usize, usize)> = (0..to - from).map(|i| (i, 0)).collect();
        // Targets are not needed; fill_batch wants k + t frames, which the video has.
        let hb = fill_batch(&set, &windows, &[], k, 1, o);
        let (b, _) = to_device(&hb, device);
        let p = model
            .forward(&b, steps, false, None)?
            .boxes
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .map_err(|e| format!("{e:?}"))?;
        let (w, h) = (self.cfg.width as f32, self.cfg.height as f32);
        for (i, video) in set.videos.iter().enumerate() {
            let mut traj: Vec<Vec<[f32; 2]>> = video.positions[..k].to_vec();
            for s in 0..steps {
                let at = |j: usize| ((i * steps + s) * o + j) * 4;
                let centre = |j: usize| {
                    let q = at(j);
                    norm_centre_to_px([p[q], p[q + 1], p[q + 2], p[q + 3]], w, h)
                };
                traj.push((0..o).map(centre).collect());
            }
            self.predicted.push(traj);
        }
        Ok(to)
    }

    /// Predicts every candidate left.
    pub fn predict_all(&mut self, model: &Rpin, device: &Device) -> Result<(), String> {
        while !self.done() {
            self.predict_next(model, SHOT_BATCH, device)?;
        }
        Ok(())
    }

    /// The predicted rollouts, `[candidate][frame][ball]` centres in pixels.
    pub fn rollouts(&self) -> &[Vec<Vec<[f32; 2]>>] {
        &self.predicted
    }

    /// Each predicted candidate's cost for `goal` by its predicted rollout, lower is better:
    /// the predicted distance from the target, or minus the least push. A rollout never keeps
    /// a resting ball exactly still, so Hitting prefers the strike whose least-moved other ball
    /// moves farthest rather than the first one past a threshold.
    /// A goal this table cannot be asked (see [`ShotGoal::check`]) is an error.
    pub fn costs(&self, goal: &ShotGoal) -> Result<Vec<f64>, String> {
        goal.check(self.cfg.radius.len())?;
        Ok(self
            .predicted
            .iter()
            .map(|p| match goal {
                ShotGoal::Hitting { within } => -(least_push(p, self.cue, *within) as f64),
                ShotGoal::Target { at, step } => distance(&p[*step], at),
            })
            .collect())
    }

    /// The predicted candidate of least cost (the first of equals); `None` before any is
    /// predicted.
    pub fn best(&self, goal: &ShotGoal) -> Result<Option<usize>, String> {
        let c = self.costs(goal)?;
        Ok((0..c.len()).min_by(|&a, &b| c[a].total_cmp(&c[b])))
    }

    /// The simulator's video of candidate `i`.
    pub fn video(&self, i: usize) -> Option<&SimbVideo> {
        self.truth.get(i)
    }

    /// Candidate `i` executed in the simulator and judged by `goal`.
    pub fn outcome(&self, i: usize, goal: &ShotGoal) -> Result<ShotOutcome, String> {
        goal.check(self.cfg.radius.len())?;
        let traj = &self
            .video(i)
            .ok_or_else(|| format!("no candidate {i}"))?
            .positions;
        let (measure, success) = match goal {
            ShotGoal::Hitting { within } => {
                let push = least_push(traj, self.cue, *within) as f64;
                (push, hits_all(traj, self.cue, *within))
            }
            ShotGoal::Target { at, step } => {
                let d = (step.saturating_sub(5)..=step + 5)
                    .filter_map(|t| traj.get(t))
                    .map(|f| distance(f, at))
                    .fold(f64::INFINITY, f64::min);
                (d, d <= TARGET_REACHED_PX)
            }
        };
        Ok(ShotOutcome {
            candidate: i,
            strike: self.strikes[i],
            measure,
            success,
        })
    }
}

pub struct PlanResult {
    pub tasks: usize,
    pub target_model: f64,
    pub target_random: f64,
    pub hit_model: f64,
    pub hit_random: f64,
}

/// Target State and Hitting on `tasks` random tables (3 balls, seeds from `seed`; the cue is
/// ball 0); `progress` sees the tasks done.
pub fn plan_simb(
    model: &Rpin,
    tasks: usize,
    seed: u64,
    device: &Device,
    mut progress: impl FnMut(usize),
) -> Result<PlanResult, String> {
    let cfg = SimbConfig::with_balls(3);
    let n_cands = candidate_actions().len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut tm, mut tr, mut hm, mut hr) = (0.0, 0.0, 0usize, 0usize);
    for task in 0..tasks {
        let (pos, _) =
            initial_state(&cfg, video_seed(seed, task as u64)).map_err(|e| e.to_string())?;
        let mut planner = ShotPlanner::new(&cfg, &pos, 0).map_err(|e| e.to_string())?;
        planner.predict_all(model, device)?;

        // Target State: the configuration 40 steps after a hidden strike.
        let hidden = rng.random_range(0..n_cands);
        let at = planner.truth[hidden].positions[40]
            .iter()
            .copied()
            .enumerate()
            .collect();
        let goal = ShotGoal::Target { at, step: 40 };
        let best = planner.best(&goal)?.unwrap_or(0);
        tm += planner.outcome(best, &goal)?.measure;
        tr += planner
            .outcome(rng.random_range(0..n_cands), &goal)?
            .measure;

        // Hitting: strike so that both other balls are hit within 50 steps.
        let goal = ShotGoal::Hitting { within: 50 };
        let chosen = planner.best(&goal)?.unwrap_or(0);
        hm += planner.outcome(chosen, &goal)?.success as usize;
        hr += planner
            .outcome(rng.random_range(0..n_cands), &goal)?
            .success as usize;
        progress(task + 1);
    }
    let n = tasks.max(1) as f64;
    Ok(PlanResult {
        tasks,
        target_model: tm / n,
        target_random: tr / n,
        hit_model: hm as f64 / n * 100.0,
        hit_random: hr as f64 / n * 100.0,
    })
}

/// [`plan_simb`]'s table, with a progress bar.
#[cfg(feature = "native")]
pub fn simb_table(
    model: &Rpin,
    tasks: usize,
    seed: u64,
    device: &Device,
) -> Result<String, String> {
    let bar = crate::io::progress_bar(tasks, "SimB planning", "tasks");
    let r = plan_simb(model, tasks, seed, device, |d| bar.set_position(d as u64))?;
    bar.finish_and_clear();
    Ok(r.table())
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

/// AUCCESS (PHYRE's metric): with `s_k` = 1 when a solving action came within the first `k`
/// attempts, `sum_k w_k s_k / sum_k w_k` over k = 1..=`max`, `w_k = ln(k + 1) - ln(k)`.
pub fn auccess(first_solved: Option<usize>, max: usize) -> f64 {
    let w = |k: usize| ((k + 1) as f64).ln() - (k as f64).ln();
    let total: f64 = (1..=max).map(w).sum();
    match first_solved {
        Some(a) if a <= max => (a..=max).map(w).sum::<f64>() / total,
        _ => 0.0,
    }
}

/// The first `n` actions of PHYRE's default set that are valid on `task`, with their balls.
pub fn valid_candidates(
    task: &crate::sim::phyre::PhyreTask,
    n: usize,
) -> Result<Vec<(crate::sim::phyre::Action, crate::sim::phyre::UserBall)>, SimError> {
    let mut out = Vec::with_capacity(n);
    for &a in crate::sim::phyre::default_actions() {
        if out.len() >= n {
            break;
        }
        if let Ok(b) = crate::sim::phyre::place_ball(task, a)? {
            out.push((a, b));
        }
    }
    Ok(out)
}

/// Model inputs for red balls placed on one PHYRE task: the first frame and the objects'
/// boxes, one sample per ball (`k = 1`).
pub fn phyre_inputs(
    task: &crate::sim::phyre::PhyreTask,
    balls: &[crate::sim::phyre::UserBall],
    objects: usize,
    device: &Device,
) -> crate::model::Batch {
    use crate::render::phyre::{model_input, rpin_inputs, rpin_objects, MODEL_SIZE};
    use crate::sim::phyre::scene_with_ball;
    let (mut images, mut boxes, mut valid) = (Vec::new(), Vec::new(), Vec::new());
    for &ball in balls {
        let bodies = scene_with_ball(task, Some(ball));
        images.extend(model_input(&bodies));
        let (b, v) = rpin_inputs(&rpin_objects(&bodies), objects);
        boxes.extend(b);
        valid.extend(v);
    }
    let images = burn::tensor::Tensor::from_data(
        burn::tensor::TensorData::new(images, [balls.len(), 1, 3, MODEL_SIZE, MODEL_SIZE]),
        device,
    );
    crate::model::Batch::new(images, &boxes, &valid, objects)
}

/// The model's inputs for one action on a PHYRE task (batch 1, padded to the model's object
/// count as in training) and how many objects the scene really has.
pub fn action_inputs(
    model: &Rpin,
    task: &PhyreTask,
    action: Action,
) -> Result<(crate::model::Batch, usize), String> {
    use crate::render::phyre::{rpin_object_indices, MODEL_SIZE};
    model.cfg.check_phyre_input(MODEL_SIZE)?;
    let ball = match crate::sim::phyre::place_ball(task, action).map_err(|e| e.to_string())? {
        Ok(b) => b,
        Err(why) => return Err(format!("invalid action: {why}")),
    };
    // Counting needs only which bodies are objects; `phyre_inputs` draws them.
    let objects = rpin_object_indices(&crate::sim::phyre::scene_with_ball(task, Some(ball))).len();
    if objects == 0 {
        return Err("the scene has no object to predict".into());
    }
    let batch = phyre_inputs(task, &[ball], model.cfg.max_num_objs, &model.device());
    Ok((batch, objects.min(model.cfg.max_num_objs)))
}

/// The classifier's success probability for each ball, in one forward pass.
pub fn score_balls(
    model: &Rpin,
    task: &crate::sim::phyre::PhyreTask,
    balls: &[crate::sim::phyre::UserBall],
    device: &Device,
) -> Result<Vec<f32>, String> {
    model.cfg.check_classifier()?;
    let steps = model.cfg.min_rollouts_for_classifier().max(1);
    let b = phyre_inputs(task, balls, model.cfg.max_num_objs, device);
    let o = model.forward(&b, steps, false, None)?;
    let s = o.score.ok_or("the model gave no success score")?;
    s.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| format!("{e:?}"))
}

/// One method's PHYRE planning result.
pub struct PhyrePlanRow {
    pub name: String,
    pub auccess: f64,
    /// Tasks solved within the attempt budget.
    pub solved: f64,
}

/// One task's planning outcome: the attempt (1-based) at which each ranking first solved it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhyreTaskResult {
    pub task: String,
    pub model_first_solved: Option<usize>,
    pub random_first_solved: Option<usize>,
}

/// AUCCESS and solved rate of the model's and the random ranking over `results`.
pub fn phyre_plan_rows(results: &[PhyreTaskResult], attempts: usize) -> Vec<PhyrePlanRow> {
    let n = results.len().max(1) as f64;
    let row = |name: &str, first: &dyn Fn(&PhyreTaskResult) -> Option<usize>| PhyrePlanRow {
        name: name.into(),
        auccess: 100.0
            * results
                .iter()
                .map(|r| auccess(first(r), attempts))
                .sum::<f64>()
            / n,
        solved: 100.0 * results.iter().filter(|r| first(r).is_some()).count() as f64 / n,
    };
    vec![
        row("rpin", &|r| r.model_first_solved),
        row("random", &|r| r.random_first_solved),
    ]
}

/// One PHYRE task's planning, step by step (the page scores and tries one piece at a time, to
/// show progress and stop when asked): the first valid candidates of PHYRE's default set,
/// scored by the classifier in batches, then tried in the simulator in ranked order. Each
/// candidate is simulated at most once.
pub struct TaskSolver {
    task: &'static PhyreTask,
    candidates: Vec<(Action, UserBall)>,
    scores: Vec<f32>,
    verdicts: Vec<Option<bool>>,
    ranking: Vec<usize>,
    tried: usize,
}

/// One simulated attempt of [`TaskSolver::attempt_next`].
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Attempt {
    /// 1-based, as AUCCESS counts.
    pub attempt: usize,
    /// Index into the candidates.
    pub candidate: usize,
    pub action: [f32; 3],
    pub score: f32,
    pub solved: bool,
    /// The task's AUCCESS if this attempt solves it (the first that does), 0 otherwise.
    pub auccess: f64,
}

impl TaskSolver {
    pub fn new(task: &'static PhyreTask, candidates: usize) -> Result<Self, String> {
        let candidates = valid_candidates(task, candidates).map_err(|e| e.to_string())?;
        if candidates.is_empty() {
            return Err(format!(
                "task {} has no valid candidate action",
                task.task_id
            ));
        }
        let n = candidates.len();
        Ok(TaskSolver {
            task,
            candidates,
            scores: Vec::with_capacity(n),
            verdicts: vec![None; n],
            ranking: Vec::new(),
            tried: 0,
        })
    }

    pub fn candidates(&self) -> &[(Action, UserBall)] {
        &self.candidates
    }

    /// The candidates flat, `[x, y, r, ball x, ball y, ball radius]` each (the action in [0, 1],
    /// the ball in scene pixels).
    pub fn candidate_rows(&self) -> Vec<f32> {
        self.candidates
            .iter()
            .flat_map(|(a, b)| [a.x, a.y, a.r, b.x as f32, b.y as f32, b.radius as f32])
            .collect()
    }

    /// Scores so far, in candidate order.
    pub fn scores(&self) -> &[f32] {
        &self.scores
    }

    pub fn fully_scored(&self) -> bool {
        self.scores.len() == self.candidates.len()
    }

    /// Scores the next `batch` candidates; returns how many are scored.
    pub fn score_next(
        &mut self,
        model: &Rpin,
        batch: usize,
        device: &Device,
    ) -> Result<usize, String> {
        let from = self.scores.len();
        let to = (from + batch.max(1)).min(self.candidates.len());
        let balls: Vec<UserBall> = self.candidates[from..to].iter().map(|c| c.1).collect();
        let s = score_balls(model, self.task, &balls, device)?;
        self.scores.extend(s);
        if self.fully_scored() {
            self.ranking = (0..self.scores.len()).collect();
            self.ranking
                .sort_by(|&a, &b| self.scores[b].total_cmp(&self.scores[a]));
        }
        Ok(self.scores.len())
    }

    /// Whether candidate `i` solves the task (simulated once, then remembered).
    pub fn verdict(&mut self, i: usize) -> Result<bool, String> {
        if let Some(v) = self.verdicts[i] {
            return Ok(v);
        }
        let out = crate::sim::phyre::simulate(self.task, Some(self.candidates[i].0), 1, false)
            .map_err(|e| e.to_string())?;
        let v = out.status == Status::Solved;
        self.verdicts[i] = Some(v);
        Ok(v)
    }

    /// The attempt (1-based) at which `order` first solves the task, within `attempts`.
    pub fn first_solved(
        &mut self,
        order: &[usize],
        attempts: usize,
    ) -> Result<Option<usize>, String> {
        for (k, &i) in order.iter().take(attempts).enumerate() {
            if self.verdict(i)? {
                return Ok(Some(k + 1));
            }
        }
        Ok(None)
    }

    /// Tries the next candidate in the classifier's ranking, as AUCCESS counts: `None` once one
    /// has solved the task or `attempts` (or every candidate) have been tried. Needs every
    /// candidate scored.
    pub fn attempt_next(&mut self, attempts: usize) -> Result<Option<Attempt>, String> {
        if !self.fully_scored() {
            return Err("the candidates are not all scored yet".into());
        }
        let solved_already =
            self.tried > 0 && self.verdicts[self.ranking[self.tried - 1]] == Some(true);
        if solved_already || self.tried >= self.ranking.len().min(attempts) {
            return Ok(None);
        }
        let i = self.ranking[self.tried];
        self.tried += 1;
        let solved = self.verdict(i)?;
        let a = self.candidates[i].0;
        Ok(Some(Attempt {
            attempt: self.tried,
            candidate: i,
            action: [a.x, a.y, a.r],
            score: self.scores[i],
            solved,
            auccess: if solved {
                auccess(Some(self.tried), attempts)
            } else {
                0.0
            },
        }))
    }
}

/// Plans one PHYRE task: ranks `candidates` valid actions by the classifier and, beside it, in
/// a random order seeded by `seed` and the task id; tries each ranking in the simulator in
/// order, up to `attempts` actions.
#[allow(clippy::too_many_arguments)]
pub fn plan_phyre_task(
    model: &Rpin,
    task: &'static PhyreTask,
    candidates: usize,
    attempts: usize,
    batch: usize,
    seed: u64,
    device: &Device,
) -> Result<PhyreTaskResult, String> {
    use rand::seq::SliceRandom;
    let mut s = TaskSolver::new(task, candidates)?;
    while !s.fully_scored() {
        s.score_next(model, batch, device)?;
    }
    let by_model = s.ranking.clone();
    let mut by_chance: Vec<usize> = (0..s.candidates.len()).collect();
    by_chance.shuffle(&mut ChaCha8Rng::seed_from_u64(
        seed ^ task_seed(&task.task_id),
    ));
    Ok(PhyreTaskResult {
        task: task.task_id.clone(),
        model_first_solved: s.first_solved(&by_model, attempts)?,
        random_first_solved: s.first_solved(&by_chance, attempts)?,
    })
}

/// The random ranking's seed depends on the task, not on its place in a run, so a resumed run
/// ranks every task as a fresh one would: the id's digits (`00012:034` is 12034).
fn task_seed(id: &str) -> u64 {
    id.bytes().filter(u8::is_ascii_digit).fold(0u64, |n, d| {
        n.wrapping_mul(10).wrapping_add((d - b'0') as u64)
    })
}

/// [`plan_phyre_task`] over `task_ids`, skipping those in `done`; `on_task` sees each new result
/// (to save it). Returns every result, `done` included, in the
/// order of `task_ids`.
#[allow(clippy::too_many_arguments)]
pub fn plan_phyre(
    model: &Rpin,
    task_ids: &[String],
    candidates: usize,
    attempts: usize,
    batch: usize,
    seed: u64,
    device: &Device,
    done: &[PhyreTaskResult],
    mut on_task: impl FnMut(&PhyreTaskResult) -> Result<(), String>,
) -> Result<Vec<PhyreTaskResult>, String> {
    use crate::sim::phyre::load_tasks;
    let tasks = load_tasks().map_err(|e| e.to_string())?;
    let mut out = Vec::with_capacity(task_ids.len());
    for id in task_ids {
        let result = match done.iter().find(|r| &r.task == id) {
            Some(r) => r.clone(),
            None => {
                let task = tasks.get(id).map_err(|e| e.to_string())?;
                let r = plan_phyre_task(model, task, candidates, attempts, batch, seed, device)?;
                on_task(&r)?;
                r
            }
        };
        out.push(result);
    }
    Ok(out)
}

/// What a PHYRE planning run was asked, the first line of its results file: a resumed run
/// must ask the same.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhyrePlanSettings {
    pub weights: String,
    pub setup: String,
    pub tasks: usize,
    pub candidates: usize,
    pub attempts: usize,
    pub seed: u64,
}

/// A PHYRE planning run's results file: the settings, then one JSON line per finished task,
/// each flushed to disk as it ends, so an interrupted run loses at most the task in flight.
#[cfg(feature = "native")]
pub struct PhyrePlanLog {
    file: std::fs::File,
    path: std::path::PathBuf,
}

#[cfg(feature = "native")]
impl PhyrePlanLog {
    /// Starts `path` afresh (refused if it exists), or with `resume` reads the tasks it holds,
    /// after checking its settings are `settings`. A last line cut short by a kill is dropped.
    pub fn open(
        path: &std::path::Path,
        settings: &PhyrePlanSettings,
        resume: bool,
    ) -> Result<(Self, Vec<PhyreTaskResult>), String> {
        use std::io::Write;
        let err = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
        let mut done = Vec::new();
        if resume {
            let text = std::fs::read_to_string(path).map_err(|e| err(&e))?;
            let mut lines = text.lines();
            let header: PhyrePlanSettings = lines
                .next()
                .and_then(|l| serde_json::from_str(l).ok())
                .ok_or_else(|| err(&"not a PHYRE planning results file"))?;
            if &header != settings {
                return Err(err(&format!(
                    "made with other settings ({}); resume with the same ones",
                    serde_json::to_string(&header).unwrap_or_default()
                )));
            }
            let rest: Vec<&str> = lines.collect();
            for (k, line) in rest.iter().enumerate() {
                match serde_json::from_str::<PhyreTaskResult>(line) {
                    Ok(r) => done.push(r),
                    Err(_) if k + 1 == rest.len() => {}
                    Err(e) => return Err(err(&format!("line {}: {e}", k + 2))),
                }
            }
            // Rewrite what was read in full, so that appending starts on a fresh line.
            let mut text = serde_json::to_string(settings).map_err(|e| err(&e))? + "\n";
            for r in &done {
                text += &(serde_json::to_string(r).map_err(|e| err(&e))? + "\n");
            }
            crate::io::write_atomic(path, text.as_bytes())?;
        } else if path.exists() {
            return Err(err(
                &"exists: pass --resume to continue it, or another --results",
            ));
        }
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| err(&e))?;
        if !resume {
            writeln!(
                file,
                "{}",
                serde_json::to_string(settings).map_err(|e| err(&e))?
            )
            .and_then(|_| file.sync_data())
            .map_err(|e| err(&e))?;
        }
        Ok((
            PhyrePlanLog {
                file,
                path: path.to_path_buf(),
            },
            done,
        ))
    }

    pub fn append(&mut self, r: &PhyreTaskResult) -> Result<(), String> {
        use std::io::Write;
        let line = serde_json::to_string(r).map_err(|e| e.to_string())?;
        writeln!(self.file, "{line}")
            .and_then(|_| self.file.sync_data())
            .map_err(|e| format!("{}: {e}", self.path.display()))
    }
}

/// The paper's PHYRE planning protocol, resumable: `settings.tasks` fold-0 test tasks spread
/// evenly over the split, each planned by [`plan_phyre_task`] (with a progress bar), saved to
/// `results` as it finishes when given (`resume` skips the tasks it holds). Returns the table
/// of AUCCESS with random beside the model.
#[cfg(feature = "native")]
pub fn phyre_table(
    model: &Rpin,
    settings: &PhyrePlanSettings,
    batch: usize,
    results: Option<&std::path::Path>,
    resume: bool,
    device: &Device,
) -> Result<String, String> {
    let test = crate::data::phyre::fold0(&settings.setup)
        .map_err(|e| e.to_string())?
        .test;
    let n = settings.tasks.min(test.len());
    let ids: Vec<String> = (0..n).map(|i| test[i * test.len() / n].clone()).collect();
    let settings = PhyrePlanSettings {
        tasks: n,
        ..settings.clone()
    };
    let (mut log, done) = match results {
        Some(path) => {
            let (log, done) = PhyrePlanLog::open(path, &settings, resume)?;
            (Some(log), done)
        }
        None => (None, Vec::new()),
    };
    let bar = crate::io::progress_bar(n, "PHYRE planning", "tasks");
    let already = ids
        .iter()
        .filter(|id| done.iter().any(|r| &r.task == *id))
        .count();
    bar.set_position(already as u64);
    let results = plan_phyre(
        model,
        &ids,
        settings.candidates,
        settings.attempts,
        batch,
        settings.seed,
        device,
        &done,
        |r| {
            bar.inc(1);
            log.as_mut().map_or(Ok(()), |log| log.append(r))
        },
    )?;
    bar.finish_and_clear();
    let mut out = format!(
        "{} fold 0: AUCCESS x100 over {} attempts, {n} test tasks spread over the split's {}, \
         {} candidate actions per task (the first valid ones of PHYRE's 10k), model '{}'\n\n\
         | method | AUCCESS | solved within {} (%) |\n| --- | ---: | ---: |\n",
        crate::data::phyre::setup_label(&settings.setup),
        settings.attempts,
        test.len(),
        settings.candidates,
        model.cfg.name,
        settings.attempts,
    );
    for r in phyre_plan_rows(&results, settings.attempts) {
        out += &format!("| {} | {:.2} | {:.1} |\n", r.name, r.auccess, r.solved);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(feature = "native")]
    #[test]
    fn a_plan_log_resumes_what_it_holds_and_refuses_what_it_does_not() {
        let dir = std::env::temp_dir().join(format!("rpin-plan-log-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("results.jsonl");
        let _ = std::fs::remove_file(&path);
        let settings = PhyrePlanSettings {
            weights: "w.safetensors".into(),
            setup: "ball_within_template".into(),
            tasks: 3,
            candidates: 10,
            attempts: 5,
            seed: 1,
        };
        let result = |task: &str, m, r| PhyreTaskResult {
            task: task.into(),
            model_first_solved: m,
            random_first_solved: r,
        };
        let (mut log, done) = PhyrePlanLog::open(&path, &settings, false).unwrap();
        assert!(done.is_empty());
        log.append(&result("00000:000", Some(2), None)).unwrap();
        log.append(&result("00001:010", None, Some(4))).unwrap();
        drop(log);
        // A fresh run never replaces saved results.
        let before = std::fs::read(&path).unwrap();
        assert!(PhyrePlanLog::open(&path, &settings, false).is_err());
        assert_eq!(std::fs::read(&path).unwrap(), before);
        // A line cut short by a kill is dropped; the rest resumes.
        let mut cut = before.clone();
        cut.extend_from_slice(b"{\"task\":\"00002:0");
        std::fs::write(&path, &cut).unwrap();
        let (mut log, done) = PhyrePlanLog::open(&path, &settings, true).unwrap();
        assert_eq!(done.len(), 2);
        assert_eq!(done[1], result("00001:010", None, Some(4)));
        log.append(&result("00002:020", Some(1), Some(1))).unwrap();
        drop(log);
        let (_, done) = PhyrePlanLog::open(&path, &settings, true).unwrap();
        assert_eq!(done.len(), 3);
        let rows = phyre_plan_rows(&done, 5);
        assert!((rows[0].solved - 200.0 / 3.0).abs() < 1e-9);
        // Other settings are refused, and the file is left as it was.
        let before = std::fs::read(&path).unwrap();
        let other = PhyrePlanSettings {
            candidates: 11,
            ..settings.clone()
        };
        assert!(PhyrePlanLog::open(&path, &other, true).is_err());
        assert_eq!(std::fs::read(&path).unwrap(), before);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn least_push_is_the_smaller_displacement_of_the_other_balls() {
        // Cue moves; ball 1 is pushed 3 px by frame 2, ball 2 drifts 0.2 px.
        let traj = vec![
            vec![[10.0, 10.0], [20.0, 20.0], [40.0, 40.0]],
            vec![[12.0, 10.0], [21.0, 20.0], [40.1, 40.0]],
            vec![[14.0, 10.0], [23.0, 20.0], [40.2, 40.0]],
        ];
        assert!((least_push(&traj, 0, 50) - 0.2).abs() < 1e-5);
        assert!(!hits_all(&traj, 0, 50));
        // Only the first frame counted: nothing moved yet.
        assert_eq!(least_push(&traj, 0, 0), 0.0);
        let mut hit = traj.clone();
        hit[2][2] = [44.0, 43.0];
        assert!((least_push(&hit, 0, 50) - 3.0).abs() < 1e-5);
        assert!(hits_all(&hit, 0, 50));
        // With ball 1 as the cue, balls 0 and 2 count: ball 0 moved 4 px.
        assert!((least_push(&hit, 1, 50) - 4.0).abs() < 1e-5);
    }
}
