#![cfg(feature = "native")]
//! SimB checked against closed-form elastic physics, plus rendering and input validation.
//! Measured figures are printed (run with `--nocapture` to see them).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rpin::data::simb::{video_frame, write_json, SimbSet};
use rpin::eval::simb::constant_velocity_with_walls;
use rpin::render::{ball_colour, exp_neg, render_simb, render_simb_f32, simb_boxes};
use rpin::sim::simb::{
    generate, initial_state, kinetic_energy, momentum, simulate, trajectory_hash, video_seed,
    SimbConfig, SimbVideo,
};
use rpin::sim::SimError;

fn dist(a: [f32; 2], b: [f32; 2]) -> f64 {
    ((a[0] as f64 - b[0] as f64).powi(2) + (a[1] as f64 - b[1] as f64).powi(2)).sqrt()
}

fn norm(v: [f64; 2]) -> f64 {
    (v[0] * v[0] + v[1] * v[1]).sqrt()
}

/// Largest penetration between two balls and largest excursion of a centre past its allowed
/// range, over a whole video.
fn overlap_and_excursion(cfg: &SimbConfig, v: &SimbVideo) -> (f64, f64) {
    let mut pen = f64::NEG_INFINITY;
    let mut exc = f64::NEG_INFINITY;
    for p in &v.positions {
        for i in 0..p.len() {
            let r = cfg.radius[i];
            let [(lx, hx), (ly, hy)] = cfg.centre_range(r);
            for (x, lo, hi) in [(p[i][0], lx, hx), (p[i][1], ly, hy)] {
                exc = exc.max((lo - x) as f64).max((x - hi) as f64);
            }
            for j in 0..i {
                let s = (cfg.radius[i] + cfg.radius[j]) as f64;
                pen = pen.max(s - dist(p[i], p[j]));
            }
        }
    }
    (pen, exc)
}

/// Number of frames at which some velocity changed (impacts of any kind).
fn velocity_changes(v: &SimbVideo) -> usize {
    v.velocities
        .windows(2)
        .filter(|w| {
            w[0].iter()
                .zip(w[1].iter())
                .any(|(a, b)| (a[0] - b[0]).abs() + (a[1] - b[1]).abs() > 1e-4)
        })
        .count()
}

#[test]
fn energy_and_momentum_conserved_in_ball_ball_impacts() {
    // A huge table so that no wall is reached within 100 frames: only ball-ball impacts change
    // velocities, so both energy and momentum must be conserved.
    let mut cfg = SimbConfig::with_balls(6);
    cfg.width = 2000;
    cfg.height = 2000;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut max_de, mut max_dp, mut impacts) = (0.0f64, 0.0f64, 0usize);
    for _ in 0..100 {
        // Random non-overlapping cluster of 6 balls in a 24x24 patch, all moving inwards-ish.
        let mut pos: Vec<[f32; 2]> = Vec::new();
        while pos.len() < 6 {
            let p = [
                988.0 + 24.0 * rng.random::<f32>(),
                988.0 + 24.0 * rng.random::<f32>(),
            ];
            if pos.iter().all(|q| dist(p, *q) >= 4.0) {
                pos.push(p);
            }
        }
        let vel: Vec<[f32; 2]> = pos
            .iter()
            .map(|p| {
                let to_c = [1000.0 - p[0], 1000.0 - p[1]];
                let l = (to_c[0] * to_c[0] + to_c[1] * to_c[1]).sqrt().max(1e-3);
                let s = 1.0 + 3.0 * rng.random::<f32>();
                let j = [rng.random::<f32>() - 0.5, rng.random::<f32>() - 0.5];
                [s * (to_c[0] / l + j[0]), s * (to_c[1] / l + j[1])]
            })
            .collect();
        let v = simulate(&cfg, &pos, &vel).unwrap();
        let e0 = kinetic_energy(&v.velocities[0]);
        let p0 = momentum(&v.velocities[0]);
        let scale: f64 = vel.iter().map(|u| norm([u[0] as f64, u[1] as f64])).sum();
        for frame in &v.velocities {
            max_de = max_de.max((kinetic_energy(frame) - e0).abs() / e0);
            let p = momentum(frame);
            max_dp = max_dp.max(norm([p[0] - p0[0], p[1] - p0[1]]) / scale);
        }
        impacts += velocity_changes(&v);
        let (pen, _) = overlap_and_excursion(&cfg, &v);
        assert!(pen <= 0.1, "penetration {pen}");
    }
    println!(
        "ball-ball clusters: {impacts} impact frames, max rel energy error {max_de:.3e}, \
         max rel momentum error {max_dp:.3e}"
    );
    assert!(
        impacts > 200,
        "test must exercise many impacts, got {impacts}"
    );
    assert!(max_de < 0.01, "energy error {max_de}");
    assert!(max_dp < 0.01, "momentum error {max_dp}");
}

/// Closed-form impact of ball 1 (moving) on ball 2, both free, equal masses: time of impact,
/// contact positions and outgoing velocities.
struct Analytic {
    t_c: f64,
    p1: [f64; 2],
    p2: [f64; 2],
    v1: [f64; 2],
    v2: [f64; 2],
}

fn analytic_impact(p1: [f64; 2], v1: [f64; 2], p2: [f64; 2], v2: [f64; 2], s: f64) -> Analytic {
    let d = [p1[0] - p2[0], p1[1] - p2[1]];
    let u = [v1[0] - v2[0], v1[1] - v2[1]];
    let a = u[0] * u[0] + u[1] * u[1];
    let b = d[0] * u[0] + d[1] * u[1];
    let c = d[0] * d[0] + d[1] * d[1] - s * s;
    let disc = b * b - a * c;
    assert!(b < 0.0 && disc > 0.0, "set-up must collide");
    let t_c = (-b - disc.sqrt()) / a;
    let q1 = [p1[0] + v1[0] * t_c, p1[1] + v1[1] * t_c];
    let q2 = [p2[0] + v2[0] * t_c, p2[1] + v2[1] * t_c];
    let n = [(q1[0] - q2[0]) / s, (q1[1] - q2[1]) / s];
    let (a1, a2) = (v1[0] * n[0] + v1[1] * n[1], v2[0] * n[0] + v2[1] * n[1]);
    Analytic {
        t_c,
        p1: q1,
        p2: q2,
        v1: [v1[0] + (a2 - a1) * n[0], v1[1] + (a2 - a1) * n[1]],
        v2: [v2[0] + (a1 - a2) * n[0], v2[1] + (a1 - a2) * n[1]],
    }
}

/// Simulates a two-ball impact on a big table and returns (max velocity error relative to the
/// incoming speed, max position error in px) over the frames after the impact.
fn two_ball_errors(
    r: [f32; 2],
    p1: [f32; 2],
    v1: [f32; 2],
    p2: [f32; 2],
    v2: [f32; 2],
) -> (f64, f64) {
    let mut cfg = SimbConfig::with_balls(2);
    cfg.width = 1000;
    cfg.height = 1000;
    cfg.radius = r.to_vec();
    cfg.frames = 40;
    let f = |a: [f32; 2]| [a[0] as f64, a[1] as f64];
    let an = analytic_impact(f(p1), f(v1), f(p2), f(v2), (r[0] + r[1]) as f64);
    let video = simulate(&cfg, &[p1, p2], &[v1, v2]).unwrap();
    let speed = norm(f(v1)).max(norm(f(v2)));
    let (mut ev, mut ep) = (0.0f64, 0.0f64);
    for t in (an.t_c.ceil() as usize + 1)..cfg.frames {
        let dt = t as f64 - an.t_c;
        for (k, (pc, vc)) in [(an.p1, an.v1), (an.p2, an.v2)].iter().enumerate() {
            let vs = f(video.velocities[t][k]);
            ev = ev.max(norm([vs[0] - vc[0], vs[1] - vc[1]]) / speed);
            let ps = f(video.positions[t][k]);
            let pa = [pc[0] + vc[0] * dt, pc[1] + vc[1] * dt];
            ep = ep.max(norm([ps[0] - pa[0], ps[1] - pa[1]]));
        }
    }
    (ev, ep)
}

#[test]
fn head_on_collisions_match_closed_form() {
    let cases = [
        // cue ball into a resting ball: velocities swap (the cue ball stops)
        (
            [2.0, 2.0],
            [470.0, 500.0],
            [3.0, 0.0],
            [500.0, 500.0],
            [0.0, 0.0],
        ),
        (
            [2.0, 2.0],
            [470.0, 500.0],
            [6.0, 0.0],
            [501.3, 500.0],
            [0.0, 0.0],
        ),
        // both moving, opposite directions
        (
            [2.0, 2.0],
            [480.0, 500.0],
            [2.5, 0.0],
            [520.0, 500.0],
            [-4.0, 0.0],
        ),
        // vertical, unequal radii (masses stay equal)
        (
            [1.5, 3.0],
            [500.0, 450.0],
            [0.0, 5.0],
            [500.0, 500.0],
            [0.0, 0.0],
        ),
    ];
    let mut worst = (0.0f64, 0.0f64);
    for (r, p1, v1, p2, v2) in cases {
        let (ev, ep) = two_ball_errors(r, p1, v1, p2, v2);
        worst = (worst.0.max(ev), worst.1.max(ep));
        assert!(
            ev < 0.01,
            "head-on velocity error {ev} for {p1:?} {v1:?} {p2:?} {v2:?}"
        );
        assert!(ep < 0.05, "head-on position error {ep} px");
    }
    // The cue ball really stops in the first case.
    let mut cfg = SimbConfig::with_balls(2);
    cfg.width = 1000;
    cfg.height = 1000;
    let v = simulate(
        &cfg,
        &[[470.0, 500.0], [500.0, 500.0]],
        &[[3.0, 0.0], [0.0, 0.0]],
    )
    .unwrap();
    let last = v.velocities.last().unwrap();
    assert!(norm([last[0][0] as f64, last[0][1] as f64]) < 0.03);
    assert!((last[1][0] - 3.0).abs() < 0.03 && last[1][1].abs() < 0.03);
    println!(
        "head-on: max velocity error {:.3e} (rel), max position error {:.3e} px",
        worst.0, worst.1
    );
}

#[test]
fn oblique_collisions_match_closed_form() {
    let mut worst = (0.0f64, 0.0f64);
    let mut n = 0;
    for &(r1, r2) in &[(2.0f32, 2.0f32), (1.5, 3.0)] {
        let s = r1 + r2;
        for &frac in &[0.1f32, 0.3, 0.5, 0.7, 0.9] {
            for &deg in &[0.0f32, 30.0, 75.0, 200.0] {
                for &speed in &[2.0f32, 4.0, 6.0] {
                    // Approach along direction `deg`, impact parameter frac * s.
                    let (sn, cs) = deg.to_radians().sin_cos();
                    let dir = [cs, sn];
                    let perp = [-sn, cs];
                    let b = frac * s;
                    let p2 = [500.0, 500.0];
                    let p1 = [
                        p2[0] - 23.7 * dir[0] + b * perp[0],
                        p2[1] - 23.7 * dir[1] + b * perp[1],
                    ];
                    let v1 = [speed * dir[0], speed * dir[1]];
                    let (ev, ep) = two_ball_errors([r1, r2], p1, v1, p2, [0.0, 0.0]);
                    assert!(
                        ev < 0.01,
                        "oblique velocity error {ev}: b={b} deg={deg} v={speed}"
                    );
                    assert!(ep < 0.05, "oblique position error {ep} px: b={b} deg={deg}");
                    worst = (worst.0.max(ev), worst.1.max(ep));
                    n += 1;
                }
            }
        }
    }
    // Both balls moving.
    let (ev, ep) = two_ball_errors(
        [2.0, 2.0],
        [480.0, 490.0],
        [3.0, 1.0],
        [515.0, 505.0],
        [-2.0, -1.5],
    );
    assert!(ev < 0.01 && ep < 0.05, "two moving balls: {ev} {ep}");
    println!(
        "oblique ({n} cases): max velocity error {:.3e} (rel), max position error {:.3e} px",
        worst.0.max(ev),
        worst.1.max(ep)
    );
}

#[test]
fn paper_videos_stay_on_table_apart_and_conserve_energy() {
    for balls in [3usize, 6] {
        let cfg = SimbConfig::with_balls(balls);
        let (mut pen, mut exc, mut de, mut changes) = (f64::MIN, f64::MIN, 0.0f64, 0usize);
        let mut ball_impacts = 0usize;
        for i in 0..200 {
            let v = generate(&cfg, video_seed(7, i)).unwrap();
            assert_eq!(v.positions.len(), cfg.frames);
            assert_eq!(v.velocities.len(), cfg.frames);
            let (p, e) = overlap_and_excursion(&cfg, &v);
            pen = pen.max(p);
            exc = exc.max(e);
            let e0 = kinetic_energy(&v.velocities[0]);
            for frame in &v.velocities {
                de = de.max((kinetic_energy(frame) - e0).abs() / e0);
            }
            changes += velocity_changes(&v);
            // frames where a ball at rest starts moving = ball-ball impacts
            ball_impacts += v
                .velocities
                .windows(2)
                .filter(|w| {
                    (0..balls)
                        .any(|k| w[0][k] == [0.0, 0.0] && (w[1][k][0] != 0.0 || w[1][k][1] != 0.0))
                })
                .count();
        }
        println!(
            "{balls} balls, 200 videos seed 7: max overlap {pen:.3e} px, max wall excursion \
             {exc:.3e} px, max rel energy error {de:.3e}, {changes} impact frames \
             ({ball_impacts} set a resting ball moving)"
        );
        assert!(pen <= 0.1, "interpenetration {pen} px");
        assert!(exc <= 0.1, "left the table by {exc} px");
        assert!(de < 0.01, "energy error {de}");
        assert!(
            ball_impacts > 50,
            "too few ball-ball impacts: {ball_impacts}"
        );
    }
}

#[test]
fn single_ball_matches_exact_wall_reflection() {
    // With one ball there are no ball-ball impacts: the simulation must match the closed-form
    // reflection baseline, which also pins the centre range to [r, W-1-r].
    let mut worst = 0.0f64;
    let (mut min_c, mut max_c) = (f32::MAX, f32::MIN);
    for (r, p, v) in [
        (2.0f32, [10.3f32, 40.2f32], [5.0f32, 3.0f32]),
        (2.0, [60.0, 3.0], [-6.0, -2.5]),
        (3.5, [30.0, 30.0], [4.0 * 0.5, 4.0 * 0.866_025_4]),
        (2.0, [31.0, 31.0], [6.0, 0.0]),
    ] {
        let mut cfg = SimbConfig::with_balls(1);
        cfg.radius = vec![r];
        let sim = simulate(&cfg, &[p], &[v]).unwrap();
        let base = constant_velocity_with_walls(&cfg, &[p], &[v], cfg.frames - 1);
        assert_eq!(base.len(), cfg.frames - 1);
        for t in 1..cfg.frames {
            worst = worst.max(dist(sim.positions[t][0], base[t - 1][0]));
            if r == 2.0 {
                min_c = min_c.min(sim.positions[t][0][0].min(sim.positions[t][0][1]));
                max_c = max_c.max(sim.positions[t][0][0].max(sim.positions[t][0][1]));
            }
        }
    }
    println!("single ball vs exact reflection: max deviation {worst:.3e} px over 99 frames");
    assert!(worst < 0.05, "deviation {worst} px");
    // The ball reaches (close to) both ends of the official range [2, 61].
    assert!((1.9..2.5).contains(&min_c), "min centre {min_c}");
    assert!(max_c > 60.5 && max_c <= 61.1, "max centre {max_c}");
}

#[test]
fn baseline_reflects_exactly() {
    let cfg = SimbConfig::paper();
    // x: 50 + 6t reaches 61 at t = 11/6, then comes back; y stays.
    let out = constant_velocity_with_walls(&cfg, &[[50.0, 10.0]], &[[6.0, 0.0]], 3);
    assert_eq!(out.len(), 3);
    assert!((out[0][0][0] - 56.0).abs() < 1e-5);
    assert!((out[1][0][0] - (61.0 - 1.0)).abs() < 1e-5);
    assert!((out[2][0][0] - (61.0 - 7.0)).abs() < 1e-5);
    assert_eq!(out[2][0][1], 10.0);
    // Going left past r = 2.
    let out = constant_velocity_with_walls(&cfg, &[[3.0, 5.0]], &[[-2.0, -4.0]], 1);
    assert!((out[0][0][0] - 3.0).abs() < 1e-5 && (out[0][0][1] - 3.0).abs() < 1e-5);
}

#[test]
fn initial_states_follow_the_paper() {
    let cfg = SimbConfig::paper();
    let mut speeds_seen = [false; 5];
    let mut dirs_seen = [false; 12];
    let mut cue_seen = [false; 3];
    for seed in 0..600 {
        let (pos, vel) = initial_state(&cfg, seed).unwrap();
        let moving: Vec<usize> = (0..3).filter(|&k| vel[k] != [0.0, 0.0]).collect();
        assert_eq!(moving.len(), 1, "exactly one ball is struck");
        let k = moving[0];
        cue_seen[k] = true;
        let v = vel[k];
        let s = (v[0] * v[0] + v[1] * v[1]).sqrt();
        let si = cfg
            .speeds
            .iter()
            .position(|&c| (c - s).abs() < 1e-5)
            .expect("speed in set");
        speeds_seen[si] = true;
        let ang = (v[1] as f64)
            .atan2(v[0] as f64)
            .to_degrees()
            .rem_euclid(360.0);
        let d = (ang / 30.0).round();
        assert!(
            (ang - d * 30.0).abs() < 1e-3,
            "direction {ang} not a multiple of 30 degrees"
        );
        dirs_seen[(d as usize) % 12] = true;
        for (k, p) in pos.iter().enumerate() {
            let [(lx, hx), (ly, hy)] = cfg.centre_range(cfg.radius[k]);
            assert!(p[0] >= lx && p[0] <= hx && p[1] >= ly && p[1] <= hy);
        }
        for i in 0..3 {
            for j in 0..i {
                assert!(dist(pos[i], pos[j]) >= 4.0, "start overlap");
            }
        }
    }
    assert!(speeds_seen.iter().all(|&b| b), "all speeds drawn");
    assert!(dirs_seen.iter().all(|&b| b), "all 12 directions drawn");
    assert!(
        cue_seen.iter().all(|&b| b),
        "every ball can be the cue ball"
    );
    // Direction k has angle 2 pi k / directions from +x towards +y (down); with 4 directions
    // the strike is exactly axis-aligned.
    let mut c1 = SimbConfig::with_balls(1);
    c1.speeds = vec![2.0];
    c1.directions = 4;
    let mut seen = Vec::new();
    for seed in 0..100 {
        let (_, vel) = initial_state(&c1, seed).unwrap();
        assert!(
            [[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0], [0.0, -2.0]].contains(&vel[0]),
            "{:?}",
            vel[0]
        );
        if !seen.contains(&vel[0]) {
            seen.push(vel[0]);
        }
    }
    assert_eq!(seen.len(), 4);
}

#[test]
fn more_balls_and_other_radii_work() {
    for n in 1..=8 {
        let cfg = SimbConfig::with_balls(n);
        let v = generate(&cfg, n as u64).unwrap();
        assert_eq!(v.positions[0].len(), n);
        let (pen, exc) = overlap_and_excursion(&cfg, &v);
        assert!(
            pen <= 0.1 && exc <= 0.1,
            "{n} balls: overlap {pen} excursion {exc}"
        );
    }
    let mut cfg = SimbConfig::with_balls(4);
    cfg.radius = vec![1.0, 2.0, 3.0, 4.5];
    for seed in 0..50 {
        let v = generate(&cfg, seed).unwrap();
        let (pen, exc) = overlap_and_excursion(&cfg, &v);
        assert!(
            pen <= 0.1 && exc <= 0.1,
            "mixed radii: overlap {pen} excursion {exc}"
        );
    }
    // Crowded but valid: 40 balls (sequential placement fallback).
    let cfg = SimbConfig::with_balls(40);
    let v = generate(&cfg, 3).unwrap();
    let (pen, exc) = overlap_and_excursion(&cfg, &v);
    println!("40 balls: overlap {pen:.3e} px, excursion {exc:.3e} px");
    assert!(pen <= 0.1 && exc <= 0.1);
}

#[test]
fn same_seed_same_trajectory() {
    let cfg = SimbConfig::paper();
    let a = generate(&cfg, 42).unwrap();
    let b = generate(&cfg, 42).unwrap();
    assert_eq!(a, b);
    assert_eq!(trajectory_hash(&a), trajectory_hash(&b));
    let c = generate(&cfg, 43).unwrap();
    assert_ne!(trajectory_hash(&a), trajectory_hash(&c));
    // Dataset video seeds are distinct and reproducible.
    let d1 = SimbSet::generate(&cfg, 4, 9).unwrap();
    let d2 = SimbSet::generate(&cfg, 4, 9).unwrap();
    assert_eq!(d1, d2);
    let hashes: Vec<u64> = d1.videos.iter().map(trajectory_hash).collect();
    for i in 0..4 {
        for j in 0..i {
            assert_ne!(hashes[i], hashes[j]);
        }
    }
    assert_eq!(d1.videos[2], generate(&cfg, video_seed(9, 2)).unwrap());
    println!(
        "trajectory_hash(paper, seed 42) = {:#018x}",
        trajectory_hash(&a)
    );
}

#[test]
fn json_dataset_round_trips() {
    let cfg = SimbConfig::paper();
    let mut buf = Vec::new();
    write_json(&mut buf, &cfg, 3, 5).unwrap();
    let parsed: SimbSet = serde_json::from_slice(&buf).unwrap();
    assert_eq!(parsed, SimbSet::generate(&cfg, 3, 5).unwrap());
    let json: serde_json::Value = serde_json::from_slice(&buf).unwrap();
    assert_eq!(json["config"]["width"], 64);
    assert_eq!(json["config"]["radius"].as_array().unwrap().len(), 3);
    assert_eq!(
        json["videos"][0]["positions"].as_array().unwrap().len(),
        100
    );
    assert_eq!(
        json["videos"][0]["positions"][0].as_array().unwrap().len(),
        3
    );
    assert_eq!(
        json["videos"][0]["velocities"][99][2]
            .as_array()
            .unwrap()
            .len(),
        2
    );
    assert!(matches!(
        write_json(Vec::new(), &cfg, 0, 5),
        Err(SimError::OutOfRange(_))
    ));
}

#[test]
fn rendering_matches_official_formula() {
    let cfg = SimbConfig::paper();
    let (w, h) = (64usize, 64usize);
    // Official palette order.
    assert_eq!(ball_colour(0), [1.0, 0.0, 0.0]);
    assert_eq!(ball_colour(1), [0.0, 1.0, 0.0]);
    assert_eq!(ball_colour(2), [0.0, 0.0, 1.0]);
    assert_eq!(ball_colour(3), [1.0, 1.0, 0.0]);
    assert_eq!(ball_colour(4), [1.0, 0.0, 1.0]);
    assert_eq!(ball_colour(5), [0.0, 1.0, 1.0]);
    // Pixel (row i, col j) is sampled at (j + 0.5, i + 0.5).
    let pos = [[10.5f32, 20.5f32], [40.5, 50.5], [30.2, 5.7]];
    let img = render_simb(&cfg, &pos);
    assert_eq!(img.len(), h * w * 3);
    let px = |i: usize, j: usize| {
        let o = (i * w + j) * 3;
        [img[o], img[o + 1], img[o + 2]]
    };
    assert_eq!(px(20, 10), [255, 0, 0]);
    assert_eq!(px(50, 40), [0, 255, 0]);
    // Off-centre ball: the pixel containing the centre is within 1/255 of the colour.
    let p = px(5, 30);
    assert!(p[0] == 0 && p[1] == 0 && p[2] >= 254, "{p:?}");
    // Far away: black. At the rim (d = r): exp(-1).
    assert_eq!(px(0, 63), [0, 0, 0]);
    assert_eq!(px(35, 25), [0, 0, 0]);
    let rim = px(20, 12)[0] as f64; // d = 2 = r
    assert!((rim - 255.0 * (-1.0f64).exp()).abs() <= 1.0, "rim {rim}");
    // Exact formula at an arbitrary pixel.
    let f = render_simb_f32(&cfg, &pos);
    assert_eq!(f.len(), 3 * h * w);
    let (i, j) = (21usize, 11usize);
    let d2 = (j as f64 + 0.5 - 10.5).powi(2) + (i as f64 + 0.5 - 20.5).powi(2);
    let expect = (-(d2 / 4.0).powi(4)).exp();
    assert!((f[i * w + j] as f64 - expect).abs() < 1e-6);
    assert_eq!(f[h * w + i * w + j], 0.0); // green channel (CHW)
                                           // CHW layout agrees with the u8 image.
    for c in 0..3 {
        for i in 0..h {
            for j in 0..w {
                let a = (f[c * h * w + i * w + j] * 255.0).round() as u8;
                assert_eq!(a, img[(i * w + j) * 3 + c]);
            }
        }
    }
    // Sum then clamp: two red balls on the same spot stay at 1.
    let mut c2 = SimbConfig::with_balls(2);
    c2.radius = vec![2.0, 2.0];
    let g = render_simb_f32(&c2, &[[10.5, 10.5], [11.0, 10.5]]);
    assert!(g.iter().all(|&x| (0.0..=1.0).contains(&x)));
    // Boxes.
    let b = simb_boxes(&cfg, &pos);
    assert_eq!(b[0], [8.5, 18.5, 12.5, 22.5]);
    // exp_neg accuracy.
    for z in [0.0, 1e-3, 0.5, 1.0, 3.7, 20.0, 100.0, 700.0] {
        let e = exp_neg(z);
        assert!(
            ((e - (-z).exp()) / (-z).exp()).abs() < 1e-12,
            "exp_neg({z})"
        );
    }
}

#[test]
fn video_frame_render_helper() {
    let cfg = SimbConfig::paper();
    let img = video_frame(&cfg, 3, 10, 4).unwrap();
    assert_eq!((img.width, img.height), (256, 256));
    assert_eq!(img.data.len(), 256 * 256 * 3);
    assert!(img.data.contains(&255));
    assert!(matches!(
        video_frame(&cfg, 3, 100, 1),
        Err(SimError::OutOfRange(_))
    ));
    assert!(matches!(
        video_frame(&cfg, 3, 0, 0),
        Err(SimError::OutOfRange(_))
    ));
}

/// The variant an error should be, compared by discriminant only.
fn same_kind(e: &SimError, kind: Kind) -> bool {
    std::mem::discriminant(e) == std::mem::discriminant(&kind(String::new()))
}

type Kind = fn(String) -> SimError;

#[test]
fn bad_inputs_give_typed_errors() {
    use rpin::sim::SimError::*;
    let ok = SimbConfig::paper();
    assert!(ok.validate().is_ok());
    let with = |f: &dyn Fn(&mut SimbConfig)| {
        let mut c = SimbConfig::paper();
        f(&mut c);
        c
    };
    let bad_cfgs: Vec<(SimbConfig, Kind)> = vec![
        (with(&|c| c.radius[1] = f32::NAN), NonFinite),
        (with(&|c| c.radius[0] = -1.0), InvalidConfig),
        (with(&|c| c.radius[2] = 0.0), InvalidConfig),
        (with(&|c| c.radius[2] = 40.0), InvalidConfig),
        (with(&|c| c.radius.clear()), InvalidConfig),
        (with(&|c| c.frames = 0), InvalidConfig),
        (with(&|c| c.speeds.clear()), InvalidConfig),
        (with(&|c| c.speeds[0] = f32::INFINITY), NonFinite),
        (with(&|c| c.speeds[0] = -2.0), InvalidConfig),
        (with(&|c| c.speeds[1] = 65.0), InvalidConfig),
        (with(&|c| c.directions = 0), InvalidConfig),
        (with(&|c| c.width = 1), InvalidConfig),
        (SimbConfig::with_balls(200), InvalidConfig),
    ];
    for (cfg, kind) in &bad_cfgs {
        let e = cfg.validate().unwrap_err();
        assert!(same_kind(&e, *kind), "unexpected error {e:?} for {cfg:?}");
        assert!(!e.to_string().is_empty());
        // Every entry point refuses it with the same error.
        assert_eq!(generate(cfg, 1).unwrap_err(), e);
        let n = cfg.radius.len();
        assert_eq!(
            simulate(cfg, &vec![[30.0, 30.0]; n], &vec![[0.0, 0.0]; n]).unwrap_err(),
            e
        );
    }
    let p = [[10.0f32, 10.0f32], [30.0, 30.0], [50.0, 50.0]];
    let v = [[1.0f32, 0.0f32], [0.0, 0.0], [0.0, 0.0]];
    assert!(simulate(&ok, &p, &v).is_ok());
    let cases: Vec<(rpin::sim::simb::BallState, Kind)> = vec![
        ((vec![[f32::NAN, 10.0], p[1], p[2]], v.to_vec()), NonFinite),
        (
            (p.to_vec(), vec![v[0], [0.0, f32::INFINITY], v[2]]),
            NonFinite,
        ),
        // overlapping start (distance 3 < 4)
        ((vec![p[0], [13.0, 10.0], p[2]], v.to_vec()), Overlap),
        // out of the table: centre must be in [2, 61]
        ((vec![p[0], p[1], [61.5, 30.0]], v.to_vec()), OutOfTable),
        ((vec![[1.9, 10.0], p[1], p[2]], v.to_vec()), OutOfTable),
        ((vec![p[0], p[1], [30.0, -5.0]], v.to_vec()), OutOfTable),
        ((p[..2].to_vec(), v.to_vec()), ShapeMismatch),
    ];
    for ((pos, vel), kind) in &cases {
        let e = simulate(&ok, pos, vel).unwrap_err();
        assert!(
            same_kind(&e, *kind),
            "unexpected error {e:?} for {pos:?} {vel:?}"
        );
    }
    // Faster than one table length per frame.
    assert!(matches!(
        simulate(&ok, &p, &[[60.0, 30.0], [0.0, 0.0], [0.0, 0.0]]),
        Err(SimError::OutOfRange(_))
    ));
    // Touching (distance exactly 4) and the exact range ends are allowed.
    assert!(simulate(&ok, &[[2.0, 2.0], [6.0, 2.0], [61.0, 61.0]], &v).is_ok());
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "throughput is only meaningful in release builds"
)]
fn generation_is_fast_enough() {
    let vps = rpin::bench::simb_videos_per_sec(1.0);
    println!("simb_videos_per_s {vps:.1} (paper config, 100 frames, one thread)");
    assert!(vps >= 200.0, "{vps} videos/s");
}

#[cfg(feature = "native")]
mod cli {
    use std::process::Command;

    fn command(args: &[&str]) -> Command {
        let mut c = Command::new(env!("CARGO_BIN_EXE_rpin"));
        c.args(args);
        c
    }

    fn rpin(args: &[&str]) -> std::process::Output {
        command(args).output().expect("run rpin")
    }

    /// [`rpin`] on a command line split at whitespace (the temporary paths have none).
    fn rpin_line(line: &str) -> std::process::Output {
        rpin(&line.split_whitespace().collect::<Vec<_>>())
    }

    fn tmp(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("rpin-simb-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    /// Output into a pipe nobody reads (`rpin ... | head -1` after head exits) ends the process
    /// quietly instead of panicking.
    #[test]
    fn a_closed_stdout_pipe_is_not_a_panic() {
        let (reader, writer) = std::io::pipe().expect("pipe");
        drop(reader);
        let o = command(&["model", "info", "--config", "simb"])
            .stdout(writer)
            .output()
            .expect("run rpin");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!err.contains("panicked"), "{err}");
        assert_ne!(o.status.code(), Some(101), "{err}");
    }

    #[test]
    fn sim_render_and_bench_commands_work() {
        let out = tmp("d.json");
        let o = rpin_line(&format!(
            "sim simb --videos 3 --seed 4 --out {} --balls 4",
            out.display()
        ));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let d: rpin::data::simb::SimbSet =
            serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
        assert_eq!(d.videos.len(), 3);
        assert_eq!(d.cfg.radius.len(), 4);
        let cfg = rpin::sim::simb::SimbConfig::with_balls(4);
        assert_eq!(
            d.videos[1],
            rpin::sim::simb::generate(&cfg, rpin::sim::simb::video_seed(4, 1)).unwrap()
        );

        let png = tmp("f.png");
        let o = rpin_line(&format!(
            "render simb --seed 5 --frame 7 --out {} --scale 3",
            png.display()
        ));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let img = image::open(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (192, 192));

        let o = rpin(&["bench", "sim", "--secs", "0.2"]);
        assert!(o.status.success());
        let line = String::from_utf8_lossy(&o.stdout).to_string();
        let v: f64 = line
            .lines()
            .find_map(|l| l.strip_prefix("simb_videos_per_s "))
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        assert!(v > 0.0);
        assert!(
            line.lines().any(|l| l.starts_with("phyre_actions_per_s ")),
            "{line}"
        );
    }

    #[test]
    fn bad_cli_input_exits_2_with_one_line() {
        let out = tmp("bad.json");
        let o_s = out.to_str().unwrap();
        for args in [
            vec!["sim", "simb", "--videos", "2", "--out", o_s, "--balls", "0"],
            vec!["sim", "simb", "--videos", "0", "--out", o_s],
            vec![
                "sim", "simb", "--videos", "1", "--out", o_s, "--frames", "0",
            ],
            vec![
                "sim",
                "simb",
                "--videos",
                "1",
                "--out",
                "/nonexistent-dir/x/y.json",
            ],
            vec![
                "sim", "simb", "--videos", "1", "--out", o_s, "--balls", "500",
            ],
            vec!["render", "simb", "--frame", "100", "--out", o_s],
            vec!["render", "simb", "--scale", "0", "--out", o_s],
            vec!["bench", "sim", "--secs=-1"],
        ] {
            let o = rpin(&args);
            assert_eq!(o.status.code(), Some(2), "{args:?}");
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
            assert!(err.starts_with("rpin: error: "), "{err}");
            assert!(!err.contains("panicked"));
        }
        // Usage errors (clap) are one line too.
        for args in [
            vec!["sim", "simb", "--videos", "x", "--out", o_s],
            vec!["sim", "simb", "--out", o_s],
            vec!["render", "nope"],
        ] {
            let o = rpin(&args);
            assert_eq!(o.status.code(), Some(2), "{args:?}");
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
            assert!(err.starts_with("rpin: error: "), "{err}");
        }
        assert_eq!(rpin(&["--help"]).status.code(), Some(0));
    }
}

#[test]
fn user_strikes_stay_physical() {
    // The browser demo: random starts, every ball possibly moving, up to 20 px/frame.
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let (mut de, mut pen, mut exc) = (0.0f64, f64::MIN, f64::MIN);
    for n in [2usize, 3, 5] {
        let cfg = SimbConfig::with_balls(n);
        for seed in 0..60 {
            let (pos, _) = initial_state(&cfg, seed + 1000 * n as u64).unwrap();
            let vel: Vec<[f32; 2]> = (0..n)
                .map(|_| {
                    let s = 20.0 * rng.random::<f32>();
                    let a = std::f32::consts::TAU * rng.random::<f32>();
                    [s * a.cos(), s * a.sin()]
                })
                .collect();
            let v = simulate(&cfg, &pos, &vel).unwrap();
            let e0 = kinetic_energy(&v.velocities[0]);
            for frame in &v.velocities {
                de = de.max((kinetic_energy(frame) - e0).abs() / e0);
            }
            let (p, e) = overlap_and_excursion(&cfg, &v);
            pen = pen.max(p);
            exc = exc.max(e);
        }
    }
    println!(
        "user strikes (<= 20 px/frame): max rel energy error {de:.3e}, max overlap {pen:.3e} px, \
         max excursion {exc:.3e} px"
    );
    assert!(de < 0.01 && pen <= 0.1 && exc <= 0.1);
}

/// Balls that pass through each other between two frames count as touching (the straight path
/// between the frames is checked, not just the frames), and a distant ball is isolated.
#[test]
fn isolated_balls_see_contacts_between_frames() {
    use rpin::data::simb::isolated_balls;
    let cfg = SimbConfig::with_balls(3);
    // Balls 0 and 1 swap sides between frames 2 and 3 without any frame showing them close;
    // ball 2 stays 20 px away from both.
    let positions: Vec<Vec<[f32; 2]>> = (0..6)
        .map(|f| {
            let x = if f < 3 { 10.0 } else { 30.0 };
            vec![[x, 20.0], [40.0 - x, 20.0], [20.0, 45.0]]
        })
        .collect();
    let velocities = vec![vec![[0.0; 2]; 3]; 6];
    let video = SimbVideo {
        positions,
        velocities,
    };
    assert_eq!(isolated_balls(&cfg, &video, 0, 6, 2.0), vec![2]);
    // Frames 0..3 alone hold no contact: all three are isolated there.
    assert_eq!(isolated_balls(&cfg, &video, 0, 3, 2.0), vec![0, 1, 2]);
    // Ball 2 sits 26.9 px from the others' centres (radii 2): a 23 px margin makes all touch,
    // a 22 px one leaves ball 2 alone.
    assert_eq!(
        isolated_balls(&cfg, &video, 0, 3, 23.0),
        Vec::<usize>::new()
    );
    assert_eq!(isolated_balls(&cfg, &video, 0, 3, 22.0), vec![2]);
}

/// `fill_batch_of` keeps the chosen balls' boxes and targets in order and pads the rest.
#[test]
fn fill_batch_of_keeps_the_chosen_balls() {
    use rpin::data::simb::{fill_batch, fill_batch_of};
    let set = SimbSet::generate(&SimbConfig::with_balls(3), 2, 5).unwrap();
    let windows = [(0, 3), (1, 10)];
    let flips = [(false, true), (true, false)];
    let (k, t) = (4, 6);
    let all = fill_batch(&set, &windows, &flips, k, t, 3);
    let keep = [vec![0, 2], vec![1, 2]];
    let some = fill_batch_of(&set, &windows, &flips, k, t, 3, &keep);
    assert_eq!(some.images, all.images, "frames still show every ball");
    assert_eq!(some.valid, vec![1.0, 1.0, 0.0, 1.0, 1.0, 0.0]);
    for (i, kept) in keep.iter().enumerate() {
        for (frames, per, a, b) in [
            (k, 4, &all.boxes, &some.boxes),
            (t, 4, &all.targets, &some.targets),
        ] {
            for f in 0..frames {
                let at = |o: usize| ((i * frames + f) * 3 + o) * per;
                for (slot, &ball) in kept.iter().chain([&kept[0]]).enumerate() {
                    assert_eq!(b[at(slot)..at(slot) + per], a[at(ball)..at(ball) + per]);
                }
            }
        }
    }
}
