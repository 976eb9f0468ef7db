//! PHYRE ball tier (Bakhtin et al. 2019, data from phyre 0.2.2) on PHYRE's own engine, the
//! part of Box2D 2.3 it uses ([`box2d`]).
//!
//! * [`load_tasks`] decodes the 2500 shipped tasks (`assets/phyre/tasks.bin`);
//!   [`TaskSet::get`] looks one up (`"00000:000"`; instance numbers are not
//!   contiguous).
//! * [`Action`] -> red ball with PHYRE's exact mapping ([`action_to_ball`],
//!   [`place_ball`]): float32 scaling, inside-scene check on unquantised
//!   values, ties-to-even radius, truncated centre, occlusion test against
//!   every body (walls included) with PHYRE's 1e-5 px tolerance.
//! * [`simulate`] runs PHYRE's loop: up to 1000 steps of 1/60 s, SOLVED once
//!   the goal (TOUCHING) held for 180 consecutive steps; two single-circle goal
//!   bodies touch when their centres are closer than `r1 + r2 + 0.1 px`, other
//!   pairs when Box2D has a touching contact between them (`IsTouching`).
//!
//! # Bad input vs INVALID_INPUT
//! A NaN/infinite action component is a typed error
//! ([`SimError::InvalidAction`](crate::sim::SimError)); a finite component
//! outside `[0,1]`, a ball outside the scene or a ball overlapping a body is
//! PHYRE's [`Status::InvalidInput`] (not an error). A literal ball with a
//! zero/negative radius ([`simulate_user_ball`]) is a typed error.
//!
//! # Why Box2D itself
//! PHYRE's world is Box2D with fixed settings: metres (6 px per metre), gravity -9.8, density
//! 0.25 on dynamic bodies, friction 0.5, restitution 0.2, angular damping 0.01, 15 velocity and
//! 20 position iterations per 1/60 s step, sleeping and continuous collision on. Many of its
//! outcomes are chaotic: a ball resting where two bars meet rolls off to the side that the
//! solver's order of contacts favours by a rounding error, a falling ball splits its impulse
//! between stacked contacts by the order of 15 sequential-impulse iterations. An engine that
//! only resembles Box2D (rapier2d, tuned for it, reached solved F1 0.847 on
//! `labels_dev.json` and 0.688 on `labels_extra.json`) cannot follow those; Box2D 2.3's own
//! operations, in its order, reproduce PHYRE's statuses but for a handful in 75,000 and its
//! trajectories to hundredths of a pixel after 3 s (`rpin phyre-agree`).

pub mod action;
pub mod box2d;
pub mod tasks;
pub mod world;

pub use action::{
    action_to_ball, ball_occludes_body, check_ball, place_ball, round_half_even, Action, Invalid,
    UserBall,
};
pub use tasks::{
    default_actions, load_tasks, parse_tasks, Body, Color, Goal, PhyreTask, Shape, ShapeType,
    TaskSet, Template, PALETTE, SCENE_SIZE,
};
pub use world::{
    pose_bodies, scene_with_ball, simulate, simulate_bodies, simulate_user_ball, simulate_with,
    trajectory_hash, BodyState, Frame, Outcome, PhyreWorld, SimParams, Status, FPS, MAX_STEPS,
    PIXELS_IN_METER, STEPS_FOR_SOLUTION,
};
