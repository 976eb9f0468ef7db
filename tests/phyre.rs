#![cfg(feature = "native")]
//! PHYRE ball-tier sandbox tests. Reference data: `tests/fixtures/` (subsets of
//! PHYRE 0.2.2 Box2D output, Apache-2.0, see the fixtures' `meta`).

use rpin::eval::agree;
use rpin::render::phyre::{
    featurize, model_input, render_indices, render_scene, rpin_object_indices, rpin_objects,
    MASK_SIZE, MODEL_SIZE,
};
use rpin::sim::phyre::{
    self, action_to_ball, default_actions, load_tasks, parse_tasks, place_ball, round_half_even,
    simulate, simulate_user_ball, trajectory_hash, Action, Body, Color, Goal, Invalid, PhyreTask,
    Shape, ShapeType, SimParams, Status, UserBall,
};
use rpin::sim::SimError;

/// Bounds of the Box2D agreement checks, a margin below what this build measures
/// (`rpin phyre-agree`): solved F1, then per template the worst solved recall (templates
/// where Box2D solves >= 5 actions) and precision (where rpin does).
/// Shared dev labels: F1 0.847, recall 0.167 (00022), precision 0.190 (00006).
/// Shared extra labels: F1 0.688, recall 0.436 (00015), precision 0.500 (00019).
/// Shipped Box2D labels of positions 10-19: F1 0.880, recall 0.545 (00019), precision 0.000
/// (00017: 5 solved, none by Box2D), so no precision bound there.
const DEV: AgreeBounds = AgreeBounds {
    f1: 0.99,
    recall: 0.8,
    precision: 0.8,
};
const EXTRA: AgreeBounds = AgreeBounds {
    f1: 0.97,
    recall: 0.8,
    precision: 0.8,
};
const BOX2D_10_19: AgreeBounds = AgreeBounds {
    f1: 0.99,
    recall: 0.8,
    precision: 0.8,
};
/// Trajectories: mean error 0.06 / 0.03 px after 1 s (trajectories.json / _extra), 1.66 / 2.75
/// px after 3 s, worst 0.95 px after 1 s.
const TRAJ_MAX_MEAN_1S: f64 = 0.02;
const TRAJ_MAX_WORST_1S: f64 = 0.1;
const TRAJ_MAX_MEAN_3S: f64 = 0.1;

struct AgreeBounds {
    f1: f64,
    recall: f64,
    precision: f64,
}

const TRAJ: &str = include_str!("fixtures/phyre_trajectories.json");
const LABELS: &str = include_str!("fixtures/phyre_labels_200.json");

fn b64(s: &str) -> Vec<u8> {
    let val = |c: u8| -> u32 {
        match c {
            b'A'..=b'Z' => (c - b'A') as u32,
            b'a'..=b'z' => (c - b'a' + 26) as u32,
            b'0'..=b'9' => (c - b'0' + 52) as u32,
            b'+' => 62,
            b'/' => 63,
            _ => panic!("bad base64"),
        }
    };
    let bytes: Vec<u8> = s
        .bytes()
        .filter(|&c| c != b'=' && !c.is_ascii_whitespace())
        .collect();
    let mut out = Vec::new();
    for chunk in bytes.chunks(4) {
        let mut acc = 0u32;
        for (i, &c) in chunk.iter().enumerate() {
            acc |= val(c) << (18 - 6 * i);
        }
        let n = chunk.len() * 6 / 8;
        for i in 0..n {
            out.push((acc >> (16 - 8 * i)) as u8);
        }
    }
    out
}

/// A PHYRE PNG (mode L, value = colour index, row 0 = scene bottom).
fn png_indices(b: &str) -> Vec<u8> {
    let img = image::load_from_memory(&b64(b)).expect("png").to_luma8();
    assert_eq!((img.width(), img.height()), (256, 256));
    img.into_raw()
}

fn traj() -> serde_json::Value {
    serde_json::from_str(TRAJ).unwrap()
}

/// Every reference run of the trajectory fixture: its task, the fixture entry and the red ball
/// PHYRE placed for its action (checked against the fixture's `user_ball`).
fn reference_runs() -> Vec<(&'static PhyreTask, serde_json::Value, UserBall)> {
    let tasks = load_tasks().unwrap();
    let mut v = traj();
    let runs = v["trajectories"].as_array_mut().unwrap();
    runs.drain(..)
        .map(|t| {
            let task = tasks.get(t["task_id"].as_str().unwrap()).unwrap();
            let ball = place_ball(task, action_of(&t["action"])).unwrap().unwrap();
            let ub = &t["user_ball"];
            let want = |k: &str| ub[k].as_i64().unwrap() as i32;
            assert_eq!(
                (ball.x, ball.y, ball.radius),
                (want("x"), want("y"), want("radius")),
                "{}",
                task.task_id
            );
            (task, t, ball)
        })
        .collect()
}

/// A file of the shared PHYRE data (`../shared/phyre/NAME`). Missing: a failure under
/// `CI=true` (the fixtures must be there), otherwise `None` and a line saying what is skipped.
fn shared_fixture(name: &str) -> Option<String> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/phyre")
        .join(name);
    match std::fs::read_to_string(&path) {
        Ok(s) => Some(s),
        Err(e) => {
            let ci = std::env::var("CI").is_ok_and(|v| v == "true");
            assert!(!ci, "{}: {e} (required when CI=true)", path.display());
            eprintln!("skipped: {} is missing ({e})", path.display());
            None
        }
    }
}

fn action_of(v: &serde_json::Value) -> Action {
    let a: Vec<f32> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect();
    Action::new(a[0], a[1], a[2])
}

// ---------------------------------------------------------------- tasks

#[test]
fn task_file_decodes_all_tasks() {
    let t = load_tasks().unwrap();
    assert_eq!(t.len(), 2500);
    assert_eq!(t.templates.len(), 25);
    for task in t.iter() {
        assert!(task.bodies.len() >= 6);
        assert!(task.bodies[..4]
            .iter()
            .all(|b| b.is_wall && !b.dynamic && b.color == Color::Black));
        assert!(task.bodies[4..].iter().all(|b| !b.is_wall));
        assert_eq!(task.goal.relation, 6);
        assert!(!task.description.is_empty());
    }
    let t0 = t.get("00000:000").unwrap();
    assert_eq!(t0.bodies[4].position, [89.6, 58.7]);
    assert_eq!(t0.bodies[5].shapes, vec![Shape::Circle { radius: 15.5 }]);
    assert_eq!(
        t0.description,
        "Make sure the green ball is touching the blue ball."
    );
    // Instance numbers are not contiguous.
    assert!(t.get("00002:007").is_ok());
    assert!(matches!(t.get("00002:000"), Err(SimError::UnknownTask(_))));
    // Two-ball goal templates.
    let two: std::collections::BTreeSet<&str> = t
        .iter()
        .filter(|x| x.is_two_ball_goal())
        .map(|x| x.template_id.as_str())
        .collect();
    assert_eq!(
        two.into_iter().collect::<Vec<_>>(),
        vec!["00000", "00018", "00022", "00023"]
    );
}

#[test]
fn featurisation_matches_phyre_initial_features() {
    let v = traj();
    let tasks = load_tasks().unwrap();
    let fi = v["featurized_initial"].as_object().unwrap();
    for (id, feats) in fi {
        let task = tasks.get(id).unwrap();
        let ours = featurize(&task.bodies);
        let feats = feats.as_array().unwrap();
        assert_eq!(ours.len(), feats.len(), "{id}");
        for (o, f) in ours.iter().zip(feats) {
            for (k, x) in f.as_array().unwrap().iter().enumerate() {
                let x = x.as_f64().unwrap() as f32;
                assert!(
                    (o[k] - x).abs() < 2e-6,
                    "{id} feature {k}: ours {} phyre {x}",
                    o[k]
                );
            }
        }
    }
}

// ---------------------------------------------------------------- actions

#[test]
fn action_mapping_readme_examples() {
    let acts = default_actions();
    assert_eq!(acts.len(), 10_000);
    assert_eq!(acts[0], Action::new(0.5986585, 0.15601864, 0.15599452));
    let want = [
        (152, 39, 7),
        (212, 54, 7),
        (46, 77, 18),
        (110, 74, 20),
        (35, 74, 13),
    ];
    for (a, (x, y, r)) in acts.iter().zip(want) {
        assert_eq!(
            action_to_ball(*a).unwrap(),
            Ok(UserBall { x, y, radius: r })
        );
    }
}

#[test]
fn radius_rounds_half_to_even() {
    assert_eq!(round_half_even(4.5), 4.0);
    assert_eq!(round_half_even(5.5), 6.0);
    assert_eq!(round_half_even(6.5), 6.0);
    assert_eq!(round_half_even(6.500001), 7.0);
    // Find f32 actions whose scaled radius 2 + 30 r is exactly k + 0.5.
    let mut ties = 0;
    for target in [4.5f32, 5.5, 10.5, 11.5, 20.5, 21.5] {
        let mut a = (target - 2.0) / 30.0;
        let mut found = false;
        for _ in 0..64 {
            let r = a * 30.0 + 2.0;
            if r == target {
                found = true;
                break;
            }
            a = if r < target {
                f32::from_bits(a.to_bits() + 1)
            } else {
                f32::from_bits(a.to_bits() - 1)
            };
        }
        if found {
            let ball = action_to_ball(Action::new(0.5, 0.5, a)).unwrap().unwrap();
            assert_eq!(ball.radius as f32, round_half_even(target), "r = {target}");
            assert_eq!(ball.radius % 2, 0, "ties go to even");
            ties += 1;
        }
    }
    assert!(ties >= 2, "found only {ties} exact-tie actions");
    // x, y truncate (253.725 -> 253, 127.5 -> 127).
    let b = action_to_ball(Action::new(0.995, 0.5, 0.0))
        .unwrap()
        .unwrap();
    assert_eq!((b.x, b.y, b.radius), (253, 127, 2));
}

#[test]
fn out_of_range_and_outside_scene_are_invalid_input() {
    assert_eq!(
        action_to_ball(Action::new(1.01, 0.5, 0.5)).unwrap(),
        Err(Invalid::OutOfRange)
    );
    assert_eq!(
        action_to_ball(Action::new(0.5, -0.01, 0.5)).unwrap(),
        Err(Invalid::OutOfRange)
    );
    assert_eq!(
        action_to_ball(Action::new(0.5, 0.5, -0.5)).unwrap(),
        Err(Invalid::OutOfRange)
    );
    // x = 0 with r = 2 is outside the scene (needs r <= x).
    assert_eq!(
        action_to_ball(Action::new(0.0, 0.5, 0.0)).unwrap(),
        Err(Invalid::OutsideScene)
    );
    // Check on unquantised values: x = 255 * a must be <= 256 - r.
    assert_eq!(
        action_to_ball(Action::new(1.0, 0.5, 0.1)).unwrap(),
        Err(Invalid::OutsideScene)
    );
    let task = load_tasks().unwrap().get("00000:000").unwrap();
    let o = simulate(task, Some(Action::new(1.5, 0.5, 0.5)), 1, true).unwrap();
    assert_eq!(o.status, Status::InvalidInput);
    assert!(o.frames.is_empty());
}

#[test]
fn invalid_input_matches_box2d_labels() {
    let v: serde_json::Value = serde_json::from_str(LABELS).unwrap();
    let tasks = load_tasks().unwrap();
    let acts = default_actions();
    let mut n = 0;
    for (id, codes) in v["tasks"].as_object().unwrap() {
        let task = tasks.get(id).unwrap();
        for (i, c) in codes.as_array().unwrap().iter().enumerate() {
            let invalid_ref = c.as_i64().unwrap() == 0;
            let ours = place_ball(task, acts[i]).unwrap();
            assert_eq!(
                ours.is_err(),
                invalid_ref,
                "{id} action {i}: ours {ours:?}, Box2D code {c}"
            );
            n += 1;
        }
    }
    assert_eq!(n, 100 * 200);
}

fn synthetic_task(bodies: Vec<Body>, body1: usize, body2: usize) -> PhyreTask {
    let walls = load_tasks().unwrap().get("00000:000").unwrap().bodies[..4].to_vec();
    let mut all = walls;
    all.extend(bodies);
    PhyreTask {
        task_id: "99999:000".into(),
        template_id: "99999".into(),
        instance: 0,
        position_in_template: 0,
        description: "test".into(),
        goal: Goal {
            body1: body1 + 4,
            body2: body2 + 4,
            relation: 6,
        },
        has_solutions: true,
        bodies: all,
    }
}

fn ball(dynamic: bool, color: Color, x: f64, y: f64, r: f64) -> Body {
    Body {
        dynamic,
        color,
        shape_type: ShapeType::Ball,
        diameter: 2.0 * r,
        position: [x, y],
        angle: 0.0,
        shapes: vec![Shape::Circle { radius: r }],
        is_wall: false,
    }
}

fn bar(dynamic: bool, color: Color, x: f64, y: f64, hw: f64, hh: f64, angle: f64) -> Body {
    Body {
        dynamic,
        color,
        shape_type: ShapeType::Bar,
        diameter: 2.0 * hw,
        position: [x, y],
        angle,
        shapes: vec![Shape::Polygon {
            vertices: vec![[hw, hh], [-hw, hh], [-hw, -hh], [hw, -hh]],
        }],
        is_wall: false,
    }
}

#[test]
fn occlusion_geometry() {
    // A static bar whose top edge is y = 100 for x in [50, 150].
    let task = synthetic_task(
        vec![bar(false, Color::Black, 100.0, 95.0, 50.0, 5.0, 0.0)],
        0,
        0,
    );
    let at = |x, y, r| phyre::check_ball(&task, UserBall { x, y, radius: r });
    assert!(at(100, 110, 10).is_ok(), "touching the bar is allowed");
    assert_eq!(at(100, 109, 10), Err(Invalid::Occludes(4)));
    assert_eq!(at(100, 95, 3), Err(Invalid::Occludes(4)), "centre inside");
    assert_eq!(
        at(157, 107, 10),
        Err(Invalid::Occludes(4)),
        "corner (150, 100) at distance 9.9"
    );
    assert!(
        at(158, 108, 11).is_ok(),
        "corner distance sqrt(128) = 11.31 > 11"
    );
    // Walls count: bottom wall top edge is y = 0, left wall right edge x = 0.
    assert!(at(20, 10, 10).is_ok());
    // Circles: touching allowed (distance == r1 + r2).
    let task = synthetic_task(vec![ball(true, Color::Green, 100.0, 100.0, 10.0)], 0, 0);
    let at = |x, y, r| phyre::check_ball(&task, UserBall { x, y, radius: r });
    assert!(at(120, 100, 10).is_ok());
    assert_eq!(at(119, 100, 10), Err(Invalid::Occludes(4)));
    assert!(at(112, 116, 10).is_ok(), "3-4-5: distance 20");
}

// ---------------------------------------------------------------- success rule

#[test]
fn two_ball_touching_uses_point_one_pixel_threshold() {
    for (gap, solved) in [(0.09, true), (0.11, false)] {
        let task = synthetic_task(
            vec![
                ball(false, Color::Green, 100.0, 100.0, 10.0),
                ball(false, Color::Blue, 120.0 + gap, 100.0, 10.0),
            ],
            0,
            1,
        );
        assert!(task.is_two_ball_goal());
        let o = simulate(&task, None, 1, true).unwrap();
        if solved {
            assert_eq!(o.status, Status::Solved, "gap {gap}");
            assert_eq!(
                o.steps_simulated, 179,
                "true from the start: indices 0..179"
            );
            assert_eq!(o.solved_states.len(), 180);
        } else {
            assert_eq!(o.status, Status::NotSolved, "gap {gap}");
            assert_eq!(o.steps_simulated, 1000);
            assert_eq!(o.solved_states.len(), 1000);
        }
    }
}

/// A dynamic green ball (radius 8) at `ball_at` (x, y) and a static purple bar at `bar_at`
/// (x, y, half width; half height 5) with the goal "green touches purple".
fn green_ball_over_purple_bar(bar_at: (f64, f64, f64), ball_at: (f64, f64)) -> PhyreTask {
    let (bx, by, bw) = bar_at;
    synthetic_task(
        vec![
            bar(false, Color::Purple, bx, by, bw, 5.0, 0.0),
            ball(true, Color::Green, ball_at.0, ball_at.1, 8.0),
        ],
        1,
        0,
    )
}

#[test]
fn contact_goal_resting_ball_is_solved_and_separated_is_not() {
    // A green ball dropped onto a purple static bar: solved after landing.
    let task = green_ball_over_purple_bar((128.0, 50.0, 60.0), (128.0, 80.0));
    let o = simulate(&task, None, 1, true).unwrap();
    assert_eq!(o.status, Status::Solved);
    let first = o.solved_states.iter().position(|&s| s).unwrap();
    // Free fall of 17 px takes sqrt(2 * 17 / 58.8) = 0.76 s = 45 steps.
    assert!((40..50).contains(&first), "first contact at step {first}");
    // It bounces once (7.5 m/s impact > Box2D's 1 m/s restitution threshold),
    // then rests: solved 180 steps after the last non-touching step.
    let last_false = o.solved_states.iter().rposition(|&x| !x).unwrap();
    assert!(last_false > first, "the ball bounced off");
    assert_eq!(o.steps_simulated, last_false + 180);
    // The same ball far away from the bar: never touching.
    let task = green_ball_over_purple_bar((60.0, 50.0, 30.0), (200.0, 80.0));
    let o = simulate(&task, None, 1, false).unwrap();
    assert_eq!(o.status, Status::NotSolved);
    assert_eq!(o.steps_simulated, 1000);
}

#[test]
fn solved_run_streak_must_be_consecutive() {
    // A ball bouncing on the goal bar: the streak only counts once it rests.
    let task = green_ball_over_purple_bar((128.0, 20.0, 100.0), (128.0, 200.0));
    let o = simulate(&task, None, 1, true).unwrap();
    assert_eq!(o.status, Status::Solved);
    let s = &o.solved_states;
    let last_false = s.iter().rposition(|&x| !x).unwrap();
    assert_eq!(o.steps_simulated, last_false + 180);
    assert!(s[last_false + 1..].iter().all(|&x| x));
}

// ---------------------------------------------------------------- trajectories

#[test]
fn frames_follow_phyre_stride_convention() {
    let task = load_tasks().unwrap().get("00000:000").unwrap();
    let o = simulate(task, Some(default_actions()[0]), 60, true).unwrap();
    assert_eq!(o.status, Status::NotSolved);
    assert_eq!(o.frames.len(), 17, "step indices 0, 60, ..., 960");
    for (k, f) in o.frames.iter().enumerate() {
        assert_eq!(f.step_index, 60 * k);
        assert_eq!(f.bodies.len(), task.bodies.len() + 1);
    }
    // Frame 0 is after one step: the ball has fallen g dt^2 = 58.8/3600 px.
    let fell = 39.0 - o.frames[0].bodies[6].y;
    assert!((fell - 58.8 / 3600.0).abs() < 2e-3, "fell {fell}");
    // Walls never move.
    assert_eq!(o.frames[16].bodies[0].y, -2.5);
}

#[test]
fn free_fall_matches_box2d_frame_one() {
    // Frame 1 (after 61 steps) of every reference run: falling bodies agree.
    let mut checked = 0;
    for (task, t, ball) in reference_runs() {
        let o = simulate(task, Some(action_of(&t["action"])), 60, true).unwrap();
        assert_eq!(o.user_ball, Some(ball));
        // The user ball's first second is usually free fall; compare when the
        // reference ball fell exactly 61*62/2 g dt^2.
        let r = t["frame1_bodies"].as_array().unwrap().last().unwrap();
        let ry = r[1].as_f64().unwrap();
        let expect = ball.y as f64 - 58.8 / 3600.0 * (61.0 * 62.0 / 2.0);
        if (ry - expect).abs() < 1e-2 {
            let ours = o.frames[1].bodies.last().unwrap().y;
            assert!(
                (ours - ry).abs() < 0.05,
                "{}: ours {ours} Box2D {ry}",
                task.task_id
            );
            checked += 1;
        }
    }
    assert!(checked >= 5, "only {checked} free-fall runs");
}

#[test]
fn determinism_same_action_same_hash() {
    let tasks = load_tasks().unwrap();
    let task = tasks.get("00012:002").unwrap();
    let a = default_actions()[35];
    let h1 = trajectory_hash(&simulate(task, Some(a), 1, true).unwrap());
    let h2 = trajectory_hash(&simulate(task, Some(a), 1, true).unwrap());
    assert_eq!(h1, h2);
    let h3 = trajectory_hash(&simulate(task, Some(default_actions()[36]), 1, true).unwrap());
    assert_ne!(h1, h3);
    // Also across threads.
    let h4 = std::thread::spawn(move || {
        let task = load_tasks().unwrap().get("00012:002").unwrap();
        trajectory_hash(&simulate(task, Some(a), 1, true).unwrap())
    })
    .join()
    .unwrap();
    assert_eq!(h1, h4);
}

#[test]
fn early_exit_when_asleep_does_not_change_outcomes() {
    let tasks = load_tasks().unwrap();
    let acts = default_actions();
    let slow = SimParams {
        early_exit_when_asleep: false,
        ..SimParams::default()
    };
    for (id, ai) in [
        ("00000:000", 48),
        ("00002:007", 45),
        ("00012:002", 1),
        ("00020:000", 1),
    ] {
        let task = tasks.get(id).unwrap();
        let fast = simulate(task, Some(acts[ai]), 60, true).unwrap();
        let full = phyre::simulate_with(task, Some(acts[ai]), 60, true, &slow).unwrap();
        assert_eq!(fast.status, full.status, "{id}");
        assert_eq!(fast.steps_simulated, full.steps_simulated, "{id}");
        assert_eq!(fast.frames.len(), full.frames.len(), "{id}");
        assert_eq!(fast.solved_states, full.solved_states, "{id}");
        // Nothing moves in a sleeping Box2D world: the frames are the same too.
        assert_eq!(fast.frames, full.frames, "{id}");
    }
}

// ---------------------------------------------------------------- rendering

#[test]
fn render_matches_phyre_initial_images_exactly() {
    for (task, t, ball) in reference_runs() {
        let want = png_indices(t["image_initial_no_action_png"].as_str().unwrap());
        assert_eq!(
            render_indices(&task.bodies),
            want,
            "{} without ball",
            task.task_id
        );
        let bodies = phyre::scene_with_ball(task, Some(ball));
        let want = png_indices(t["image_initial_with_ball_png"].as_str().unwrap());
        assert_eq!(render_indices(&bodies), want, "{} with ball", task.task_id);
    }
}

#[test]
fn render_of_box2d_poses_matches_phyre_frame_images() {
    // Poses are stored with 4 decimals, so allow a handful of edge pixels.
    let mut worst = 0;
    for (task, t, ball) in reference_runs() {
        let mut bodies = phyre::scene_with_ball(task, Some(ball));
        for (b, p) in bodies
            .iter_mut()
            .zip(t["frame1_bodies"].as_array().unwrap())
        {
            b.position = [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()];
            b.angle = p[2].as_f64().unwrap();
        }
        let want = png_indices(t["image_frame1_stride60_png"].as_str().unwrap());
        let got = render_indices(&bodies);
        let diff = got.iter().zip(&want).filter(|(a, b)| a != b).count();
        worst = worst.max(diff);
    }
    assert!(worst <= 8, "worst frame differs in {worst} pixels");
}

#[test]
fn scene_image_is_upright_rgb_with_palette() {
    let task = load_tasks().unwrap().get("00000:000").unwrap();
    let rgb = render_scene(&task.bodies);
    assert_eq!(rgb.len(), 256 * 256 * 3);
    // Green ball centre (89.6, 58.7): upright row = 255 - 58.
    let px = |x: usize, row: usize| &rgb[(row * 256 + x) * 3..(row * 256 + x) * 3 + 3];
    assert_eq!(px(89, 255 - 58), &[107, 206, 187]);
    assert_eq!(px(192, 255 - 66), &[24, 119, 242]);
    assert_eq!(px(5, 5), &[255, 255, 255]);
}

#[test]
fn model_input_is_rpin_downsample() {
    let task = load_tasks().unwrap().get("00000:000").unwrap();
    let idx = render_indices(&task.bodies);
    let x = model_input(&task.bodies);
    assert_eq!(x.len(), 3 * MODEL_SIZE * MODEL_SIZE);
    assert!(x.iter().all(|&v| (0.0..=1.0).contains(&v)));
    let n = MODEL_SIZE * MODEL_SIZE;
    for y in 0..MODEL_SIZE {
        for xx in 0..MODEL_SIZE {
            let c = idx[(2 * y) * 256 + 2 * xx] as usize;
            let rgb = rpin::sim::phyre::PALETTE[c];
            for ch in 0..3 {
                assert_eq!(x[ch * n + y * MODEL_SIZE + xx], rgb[ch] as f32 / 255.0);
            }
        }
    }
}

#[test]
fn rpin_boxes_and_masks() {
    let tasks = load_tasks().unwrap();
    let task = tasks.get("00000:000").unwrap();
    let ball = place_ball(task, default_actions()[0]).unwrap().unwrap();
    let bodies = phyre::scene_with_ball(task, Some(ball));
    assert_eq!(rpin_object_indices(&bodies), vec![4, 5, 6]);
    let objs = rpin_objects(&bodies);
    assert_eq!(objs.len(), 3);
    // Green ball r = 7.5 at (89.6, 58.7): pixels 82..=96 x 51..=65.
    let k = 127.0 / 255.0;
    let g = &objs[0];
    assert_eq!(g.box_xyxy, [82.0 * k, 51.0 * k, 96.0 * k, 65.0 * k]);
    assert_eq!(g.mask.len(), MASK_SIZE * MASK_SIZE);
    let m = |x: usize, y: usize| g.mask[y * MASK_SIZE + x];
    assert_eq!(m(10, 10), 1);
    assert_eq!(m(0, 0), 0, "disc corners are empty");
    assert_eq!(m(10, 0), 1);
    let [xc, yc, w, h] = g.box_xcycwh_normalised();
    assert!((xc - 89.0 * k / 128.0).abs() < 1e-5 && (yc - 58.0 * k / 128.0).abs() < 1e-5);
    assert!((w - (14.0 * k + 1.0) / 128.0).abs() < 1e-6 && (h - w).abs() < 1e-6);
    // Red ball last; jars are boxed as a whole and static bodies are skipped.
    assert_eq!(objs[2].body_index, 6);
    let jt = tasks.get("00002:007").unwrap();
    let ji = rpin_object_indices(&jt.bodies);
    assert!(ji.iter().all(|&i| jt.bodies[i].dynamic));
}

// ---------------------------------------------------------------- bad input

#[test]
fn bad_inputs_are_typed_errors() {
    let tasks = load_tasks().unwrap();
    assert!(matches!(tasks.get("nope"), Err(SimError::UnknownTask(_))));
    assert!(matches!(
        tasks.get("00000:100"),
        Err(SimError::UnknownTask(_))
    ));
    let task = tasks.get("00000:000").unwrap();
    for a in [
        Action::new(f32::NAN, 0.5, 0.5),
        Action::new(0.5, f32::INFINITY, 0.5),
        Action::new(0.5, 0.5, f32::NAN),
    ] {
        assert!(matches!(
            simulate(task, Some(a), 1, false),
            Err(SimError::InvalidAction(_))
        ));
    }
    assert!(matches!(
        simulate(task, None, 0, false),
        Err(SimError::BadArgument(_))
    ));
    for r in [0, -3] {
        let e = simulate_user_ball(
            task,
            UserBall {
                x: 100,
                y: 100,
                radius: r,
            },
            1,
            false,
        );
        assert!(matches!(e, Err(SimError::InvalidAction(_))), "radius {r}");
    }
    // A literal ball outside the scene or on a body is INVALID_INPUT, not an error.
    let o = simulate_user_ball(
        task,
        UserBall {
            x: 1,
            y: 100,
            radius: 5,
        },
        1,
        false,
    )
    .unwrap();
    assert_eq!(o.status, Status::InvalidInput);
    let o = simulate_user_ball(
        task,
        UserBall {
            x: 90,
            y: 60,
            radius: 5,
        },
        1,
        false,
    )
    .unwrap();
    assert_eq!(o.status, Status::InvalidInput);
    assert!(rpin::cli::action("0.5,nan,0.5").is_err());
    assert!(rpin::cli::action("0.5,0.5").is_err());
    assert!(rpin::cli::action("0.5,0.5,0.5").is_ok());
    assert!(SimError::UnknownTask("x".into())
        .to_string()
        .contains("unknown task"));
    let _: &dyn std::error::Error = &SimError::NonFinite("x".into());
}

#[test]
fn malformed_task_files_are_rejected() {
    let good = rpin::sim::phyre::tasks::TASKS_BIN;
    assert!(parse_tasks(good).is_ok());
    for cut in [0, 7, 8, 100, good.len() / 2, good.len() - 1] {
        assert!(
            matches!(parse_tasks(&good[..cut]), Err(SimError::BadTaskFile(_))),
            "cut at {cut}"
        );
    }
    let mut bad_magic = good.to_vec();
    bad_magic[0] = b'X';
    assert!(matches!(
        parse_tasks(&bad_magic),
        Err(SimError::BadTaskFile(_))
    ));
    let mut trailing = good.to_vec();
    trailing.push(0);
    assert!(matches!(
        parse_tasks(&trailing),
        Err(SimError::BadTaskFile(_))
    ));
    // A circle with radius 0 or -1: patch the value table entry of a radius.
    let t = load_tasks().unwrap();
    let r = match t.get("00000:000").unwrap().bodies[5].shapes[0] {
        Shape::Circle { radius } => radius,
        _ => unreachable!(),
    };
    for v in [0.0f64, -1.0, f64::NAN] {
        let mut b = good.to_vec();
        let n = u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize;
        let pos = (0..n)
            .find(|&i| b[12 + 8 * i..20 + 8 * i] == r.to_le_bytes())
            .unwrap();
        b[12 + 8 * pos..20 + 8 * pos].copy_from_slice(&v.to_le_bytes());
        assert!(
            matches!(parse_tasks(&b), Err(SimError::BadTaskFile(_))),
            "radius {v}"
        );
    }
}

// ---------------------------------------------------------------- CLI

fn rpin_cli(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_rpin"))
        .args(args)
        .output()
        .expect("run rpin")
}

#[test]
fn cli_bad_input_exits_2_with_one_line() {
    let out = std::env::temp_dir().join(format!("rpin_test_{}.png", std::process::id()));
    let out = out.to_str().unwrap();
    for line in [
        "render phyre --task 00000:000 --action nan,0.5,0.5 --out OUT",
        "render phyre --task 00000:999 --out OUT",
        "render phyre --task 00000:000 --action 0.5,0.5 --out OUT",
        "render phyre --task 00000:000 --action 0.5,0.5,0.5 --frame 99 --out OUT",
        "phyre-agree --labels /nonexistent/labels.json",
        "phyre-agree --labels /nonexistent/labels.json --sim no_such_setting=1",
        "phyre-agree --labels /nonexistent/labels.json --sim velocity_iterations=NaN",
        "phyre-agree --labels /nonexistent/labels.json --sim early_exit_when_asleep",
        "bench sim --sim position_iterations=two",
        "bench sim --sim velocity_iterations=0",
    ] {
        let args: Vec<&str> = line
            .split_whitespace()
            .map(|a| if a == "OUT" { out } else { a })
            .collect();
        let o = rpin_cli(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.starts_with("rpin: error: "), "{err}");
    }
}

#[test]
fn cli_render_writes_png() {
    let out = std::env::temp_dir().join(format!("rpin_render_{}.png", std::process::id()));
    let o = rpin_cli(&[
        "render",
        "phyre",
        "--task",
        "00000:000",
        "--action",
        "0.5986585,0.15601864,0.15599452",
        "--frame",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let img = image::open(&out).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), (256, 256));
    // The red ball is visible somewhere.
    assert!(img.pixels().any(|p| p.0 == [243, 79, 70]));
    let _ = std::fs::remove_file(&out);
}

#[test]
fn cli_phyre_agree_last_line_format() {
    let v: serde_json::Value = serde_json::from_str(LABELS).unwrap();
    let mut tasks = serde_json::Map::new();
    for id in ["00002:007", "00012:002"] {
        let l: Vec<serde_json::Value> = v["tasks"][id].as_array().unwrap()[..40].to_vec();
        tasks.insert(id.into(), serde_json::Value::Array(l));
    }
    let path = std::env::temp_dir().join(format!("rpin_labels_{}.json", std::process::id()));
    std::fs::write(&path, serde_json::json!({ "tasks": tasks }).to_string()).unwrap();
    let o = rpin_cli(&["phyre-agree", "--labels", path.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    let last = text.trim_end().lines().last().unwrap();
    let w: Vec<&str> = last.split(' ').collect();
    assert_eq!(w.len(), 7, "{last}");
    assert_eq!(
        (w[0], w[2], w[4], w[6]),
        ("agreement", "solved_f1", "invalid", "(n=80)"),
        "{last}"
    );
    for k in [1, 3, 5] {
        let x: f64 = w[k].parse().unwrap();
        assert!((0.0..=1.0).contains(&x), "{last}");
    }
    assert_eq!(
        w[5], "1.00000",
        "INVALID_INPUT agreement on these tasks is exact: {last}"
    );
    assert!(
        text.contains("00002") && text.contains("00012"),
        "per-template table"
    );
    let _ = std::fs::remove_file(&path);
}

#[test]
fn rpin_frames_follow_the_simulation() {
    let tasks = load_tasks().unwrap();
    let task = tasks.get("00002:007").unwrap();
    let o = simulate(task, Some(default_actions()[45]), 60, true).unwrap();
    let frames = rpin::render::phyre::rpin_frames(task, &o).unwrap();
    assert_eq!(frames.len(), o.frames.len());
    let n = frames[0].objects.len();
    for f in &frames {
        assert_eq!(f.image_indices.len(), MODEL_SIZE * MODEL_SIZE);
        assert_eq!(f.objects.len(), n, "same objects in every frame");
        assert!(f.objects.iter().all(|b| b.visible));
        for b in &f.objects {
            let [x1, y1, x2, y2] = b.box_xyxy;
            assert!(0.0 <= x1 && x1 <= x2 && x2 <= 127.0 && 0.0 <= y1 && y1 <= y2 && y2 <= 127.0);
        }
    }
    // The red ball (last object) falls: its box moves down between frames 0 and 1.
    let last = n - 1;
    assert!(frames[1].objects[last].box_xyxy[1] < frames[0].objects[last].box_xyxy[1]);
}

// ---------------------------------------------------------------- Box2D agreement (shared data)

/// Agreement with Box2D's statuses in a labels file: the total solved F1 and, per template, the
/// solved recall (where Box2D solves at least 5 actions) and precision (where we do), so that
/// one template's regression cannot hide in the mean.
fn check_agreement(name: &str, json: &str, tasks: usize, bounds: &AgreeBounds) {
    let labels = agree::parse_labels(json).unwrap();
    assert_eq!(labels.tasks.len(), tasks, "{name}");
    let res = agree::agree_all(load_tasks().unwrap(), &labels, &SimParams::default()).unwrap();
    let total = agree::total(&res);
    // Validity is PHYRE's exact rule: never a disagreement there.
    assert_eq!(total.invalid_agreement(), 1.0, "{name}: {:?}", total.m);
    let f1 = total.solved_f1();
    assert!(f1 >= bounds.f1, "{name}: solved F1 {f1:.4} < {}", bounds.f1);
    for (t, c) in agree::by_template(&res) {
        if c.box2d_solved() >= 5 {
            let r = c.solved_recall();
            assert!(
                r >= bounds.recall,
                "{name} {t}: solved recall {r:.3} ({:?})",
                c.m
            );
        }
        if c.ours_solved() >= 5 && bounds.precision > 0.0 {
            let p = c.solved_precision();
            assert!(
                p >= bounds.precision,
                "{name} {t}: solved precision {p:.3} ({:?})",
                c.m
            );
        }
    }
}

#[test]
fn solved_agreement_on_shared_dev_labels_per_template() {
    // PHYRE's Box2D statuses of 100 tasks (4 per template) x 500 actions.
    if let Some(json) = shared_fixture("labels_dev.json") {
        check_agreement("labels_dev.json", &json, 100, &DEV);
    }
}

#[test]
fn solved_agreement_on_shared_extra_labels_per_template() {
    // 50 tasks (positions 30-39) of the five templates that disagreed most, x 500 actions.
    if let Some(json) = shared_fixture("labels_extra.json") {
        check_agreement("labels_extra.json", &json, 50, &EXTRA);
    }
}

#[test]
fn solved_agreement_on_box2d_labels_of_unseen_tasks() {
    // 250 tasks (positions 10-19 of every template) x 200 actions, never used to choose a
    // setting: statuses from Box2D 2.3.10 (`scripts/box2d-labels.py`).
    let json = include_str!("fixtures/phyre_box2d_labels_10_19.json");
    check_agreement("phyre_box2d_labels_10_19.json", json, 250, &BOX2D_10_19);
}

#[test]
fn a_ball_dropped_on_a_bar_bounces_at_box2ds_step() {
    // 00016:399, action 61: the red ball (radius 9) falls onto a static bar and bounces within
    // step 53 by Box2D's time of impact (Box2D 2.3.10: y = 67.6270, 67.4553, 67.6153, 67.7591
    // px after steps 52-55).
    let task = load_tasks().unwrap().get("00016:399").unwrap();
    let a = Action::new(0.7024841, 0.35949114, 0.29359186);
    let box2d = [67.6270, 67.4553, 67.6153, 67.7591];
    let out = simulate(task, Some(a), 1, true).unwrap();
    let worst = (52..56)
        .map(|s| (out.frames[s].bodies.last().unwrap().y - box2d[s - 52]).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-3, "{worst} px from Box2D");
}

#[test]
fn a_ball_resting_in_a_v_drifts_as_box2ds_does() {
    // 00015:280, action 393: the green ball rests where two 5-degree bars meet, so which way
    // it starts to roll, and so the outcome, hangs on the order in which Box2D's solver visits
    // its two contacts. Box2D 2.3.10's green ball (x, y px, angle rad) after steps 4, 60, 200
    // and 400 (`scripts/box2d-labels.py`'s world); it solves.
    let task = load_tasks().unwrap().get("00015:280").unwrap();
    let out = simulate(task, Some(default_actions()[393]), 1, true).unwrap();
    assert_eq!(out.status, Status::Solved);
    let box2d = [
        (
            4,
            68.2631893157959,
            120.09349822998047,
            0.0002797774213831872,
        ),
        (
            60,
            68.26106643676758,
            120.09366989135742,
            0.00045084967860020697,
        ),
        (
            200,
            46.16682815551758,
            122.02669143676758,
            1.2604255676269531,
        ),
        (
            400,
            12.99290943145752,
            20.866597652435303,
            4.612399101257324,
        ),
    ];
    for (step, x, y, angle) in box2d {
        let g = out.frames[step].bodies[task.goal.body1];
        let d = (g.x - x).abs().max((g.y - y).abs());
        // Bit for bit until the red ball lands (step 79), within a thousandth of a pixel after.
        let tol = if step < 79 { 1e-9 } else { 1e-3 };
        assert!(
            d <= tol,
            "step {step}: ({}, {}) vs Box2D ({x}, {y})",
            g.x,
            g.y
        );
        assert!(
            (g.angle - angle).abs() <= tol,
            "step {step}: angle {}",
            g.angle
        );
    }
}

#[test]
fn positions_follow_shared_box2d_trajectories() {
    for name in ["trajectories.json", "trajectories_extra.json"] {
        let Some(json) = shared_fixture(name) else {
            continue;
        };
        let traj = agree::parse_trajectories(&json).unwrap();
        let errs =
            agree::trajectory_errors(load_tasks().unwrap(), &traj, &SimParams::default()).unwrap();
        assert_eq!(errs.len(), traj.trajectories.len());
        let s = agree::summarize(&errs);
        let line = agree::trajectory_line(&s);
        // After 1 s nearly every run is still going, and the bodies have met at most a
        // bounce or two: within hundredths of a pixel of PHYRE's Box2D.
        assert!(s[0].runs >= errs.len() * 9 / 10, "{name}: {line}");
        assert!(s[0].mean_px <= TRAJ_MAX_MEAN_1S, "{name}: {line}");
        assert!(s[0].worst_px <= TRAJ_MAX_WORST_1S, "{name}: {line}");
        assert!(s[1].mean_px <= TRAJ_MAX_MEAN_3S, "{name}: {line}");
    }
}
