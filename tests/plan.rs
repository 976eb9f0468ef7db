//! Planning a billiard shot (`plan::ShotPlanner`): batch-by-batch prediction equals one pass,
//! the simulator judges the goals, and bad goals are refused.
#![cfg(feature = "native")]

use burn::tensor::Device;
use rpin::model::weights::load_file;
use rpin::model::RpinConfig;
use rpin::plan::{candidate_actions, ShotGoal, ShotPlanner, SHOT_HORIZON};
use rpin::sim::simb::SimbConfig;

const WEIGHTS: &str = "tests/fixtures/simb_seed0/weights.safetensors";

/// Three balls in a row: striking the first to the right sets both others moving.
const ROW: [[f32; 2]; 3] = [[10.0, 32.0], [20.0, 32.0], [30.0, 32.0]];

fn strike_index(direction: usize, speed: usize) -> usize {
    direction * 5 + speed
}

#[test]
fn the_simulator_judges_hitting_and_target_state() {
    let cfg = SimbConfig::with_balls(3);
    let p = ShotPlanner::new(&cfg, &ROW, 0).unwrap();
    assert_eq!(p.strikes(), candidate_actions().as_slice());
    let hitting = ShotGoal::Hitting { within: 50 };
    // Direction 0 is +x, direction 3 is +y (it bounces between the walls at x = 10, clear of
    // the others); speed index 4 is 6 px/frame.
    let right = strike_index(0, 4);
    let across = strike_index(3, 4);
    assert!(p.outcome(right, &hitting).unwrap().success);
    let away = p.outcome(across, &hitting).unwrap();
    assert!(!away.success && away.measure == 0.0, "{away:?}");
    // A target the right strike reaches exactly at frame 40.
    let at: Vec<(usize, [f32; 2])> = p.video(right).unwrap().positions[40]
        .iter()
        .copied()
        .enumerate()
        .collect();
    let target = ShotGoal::Target { at, step: 40 };
    let hit = p.outcome(right, &target).unwrap();
    assert!(hit.success && hit.measure == 0.0, "{hit:?}");
    assert!(!p.outcome(across, &target).unwrap().success);
    assert!(p.outcome(60, &target).is_err());
    // Nothing predicted yet: no best candidate.
    assert_eq!(p.best(&hitting), Ok(None));
}

#[test]
fn predicting_in_batches_equals_one_pass() {
    let device = Device::flex();
    let cfg = RpinConfig::preset("simb").unwrap();
    let model = load_file(std::path::Path::new(WEIGHTS), Some(&cfg), &device).unwrap();
    let cfg = SimbConfig::with_balls(3);
    let mut whole = ShotPlanner::new(&cfg, &ROW, 0).unwrap();
    whole.predict_all(&model, &device).unwrap();
    let mut steps = ShotPlanner::new(&cfg, &ROW, 0).unwrap();
    let mut n = 0;
    while !steps.done() {
        let m = steps.predict_next(&model, 7, &device).unwrap();
        assert_eq!(m, (n + 7).min(60));
        n = m;
    }
    assert_eq!(whole.rollouts().len(), 60);
    assert_eq!(whole.rollouts()[0].len(), SHOT_HORIZON + 1);
    let goals = [
        ShotGoal::Hitting { within: 50 },
        ShotGoal::Target {
            at: vec![(2, [40.0, 20.0])],
            step: 30,
        },
    ];
    for goal in &goals {
        let (a, b) = (whole.costs(goal).unwrap(), steps.costs(goal).unwrap());
        assert_eq!(a.len(), 60);
        let worst = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-3, "{goal:?}: batches differ by {worst}");
        let best = whole.best(goal).unwrap().unwrap();
        assert!(a.iter().all(|&c| c >= a[best]));
    }
}

#[test]
fn bad_goals_and_tables_are_refused() {
    let cfg = SimbConfig::with_balls(3);
    let planner = ShotPlanner::new(&cfg, &ROW, 0).unwrap();
    for bad in [
        ShotGoal::Hitting { within: 0 },
        ShotGoal::Hitting {
            within: SHOT_HORIZON + 1,
        },
        ShotGoal::Target {
            at: vec![],
            step: 40,
        },
        ShotGoal::Target {
            at: vec![(3, [1.0, 1.0])],
            step: 40,
        },
        ShotGoal::Target {
            at: vec![(1, [f32::NAN, 1.0])],
            step: 40,
        },
        ShotGoal::Target {
            at: vec![(1, [1.0, 1.0])],
            step: SHOT_HORIZON + 1,
        },
    ] {
        assert!(bad.check(3).is_err(), "{bad:?}");
        // The planner refuses them too, rather than reading past its frames or balls.
        assert!(planner.costs(&bad).is_err(), "{bad:?}");
        assert!(planner.outcome(0, &bad).is_err(), "{bad:?}");
    }
    assert!(ShotPlanner::new(&cfg, &ROW, 3).is_err());
    assert!(ShotPlanner::new(&cfg, &[[1.0, 1.0], [1.5, 1.0], [30.0, 30.0]], 0).is_err());
}
