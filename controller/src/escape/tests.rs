//! The layer against a point vehicle that behaves like the penalty's local minimum:
//! it moves towards its set-point at 1 m/s but never enters the sensed spheres, so
//! in front of the block's face it stops for good.

use std::time::Duration;

use common::msg::Obstacle;
use common::scenario::Scenario;

use super::*;
use crate::Controller;
use crate::testing::scenarios::load;

/// The block of `scenarios/maps/block.json`.
const BLOCK: ([f64; 3], [f64; 3]) = ([-1.5, -4.0, 6.0], [1.5, 4.0, 14.0]);

fn closest_on_block(p: &[f64; 3]) -> [f64; 3] {
    let mut c = [0.0; 3];
    for i in 0..3 {
        c[i] = p[i].clamp(BLOCK.0[i], BLOCK.1[i]);
    }
    c
}

struct Run {
    escape: Escape,
    closest_m: f64,
    final_p: [f64; 3],
    arrived_s: Option<f64>,
}

/// Flies the point vehicle from (−17, 0, 10) towards the target (17, 0, 10) for
/// `seconds`, sensing the block as one 2 m sphere at its closest point within 4 m.
fn fly(s: &Scenario, seconds: f64) -> Run {
    let ctl = Controller::from_scenario(s).unwrap();
    let mut escape = Escape::new(s, ctl.design()).unwrap();
    let mut ctl = ctl;
    let target = s.controller.target.clone();
    let mut x = s.plant.x0.clone();
    let mut p = [-17.0, 0.0, 10.0];
    x[..3].copy_from_slice(&p);
    let mut out = ctl.step(&x, &[], &target, Duration::from_secs(1)).clone();
    let ts = s.controller.ts;
    let (mut closest_m, mut arrived_s) = (f64::INFINITY, None);
    for k in 0..(seconds / ts) as usize {
        let t = k as f64 * ts;
        let cp = closest_on_block(&p);
        let sensed: Vec<Obstacle> = (super::stall::dist(&cp, &p) <= 4.0)
            .then(|| Obstacle::sphere(cp, 2.0))
            .into_iter()
            .collect();
        x[..3].copy_from_slice(&p);
        let (sp, _) = escape.set_point(t, &x, &sensed, &target);
        let mut step = [0.0; 3];
        let to = super::stall::dist(&sp[..3], &p);
        for i in 0..3 {
            step[i] = (sp[i] - p[i]) * (0.01 / to.max(0.01));
        }
        for i in 0..3 {
            p[i] += step[i];
        }
        // Never inside a sensed sphere: pushed back onto its surface.
        for ob in &sensed {
            let d = super::stall::dist(&p, &ob.center);
            if d < ob.radius {
                for i in 0..3 {
                    p[i] = ob.center[i] + (p[i] - ob.center[i]) * ob.radius / d;
                }
            }
        }
        closest_m = closest_m.min(super::stall::dist(&p, &closest_on_block(&p)));
        out.y_a[..3].copy_from_slice(&p);
        out.cost_avoid = if sensed.is_empty() { 0.0 } else { 1.0 };
        x[..3].copy_from_slice(&p);
        escape.observe(t, &x, &out, &sensed, &target);
        if arrived_s.is_none() && super::stall::dist(&p, &target[..3]) < 0.05 {
            arrived_s = Some(t);
        }
    }
    Run {
        escape,
        closest_m,
        final_p: p,
        arrived_s,
    }
}

fn block_scenario(enabled: bool) -> Scenario {
    let mut s = load("uav_block.toml");
    s.controller.escape.enabled = enabled;
    s
}

/// Without escape the vehicle stops in front of the block for good: the stall is
/// detected (with the time it began) and no column or flag of the layer appears.
#[test]
fn without_escape_the_stall_is_detected_and_nothing_else_changes() {
    let r = fly(&block_scenario(false), 40.0);
    let st = r.escape.stall_report();
    assert_eq!(st.episodes, 1, "{st:?}");
    assert!(st.stalled_at_end);
    let began = st.first_began_s.unwrap();
    assert!((10.0..20.0).contains(&began), "began at {began}");
    assert!(r.final_p[0] < -3.0, "stuck in front: {:?}", r.final_p);
    assert!(r.escape.columns().is_empty() && r.escape.values().is_empty());
    assert!(r.escape.escape_report().is_none());
}

/// With escape the vehicle is led around the block and the target is handed back:
/// it arrives, never nearer the block than the sensed sphere's radius.
#[test]
fn with_escape_a_detour_leads_around_the_block_and_hands_the_target_back() {
    let r = fly(&block_scenario(true), 80.0);
    let e = r.escape.escape_report().unwrap();
    let st = r.escape.stall_report();
    assert!(st.episodes >= 1, "{st:?}");
    assert!(!st.stalled_at_end);
    assert!(
        e.detours >= 1 && e.paths_found >= 1 && e.handbacks >= 1,
        "{e:?}"
    );
    assert!(r.arrived_s.is_some(), "ended at {:?}; {e:?}", r.final_p);
    // The push-out is against the sphere sensed before the move: 2 m up to its drift.
    assert!(r.closest_m >= 1.95, "{}", r.closest_m);
    eprintln!("arrived at {:?} s; {e:?}", r.arrived_s);
    assert!(e.memory_max_entries <= e.memory_capacity);
    assert_eq!(r.escape.columns().len(), r.escape.values().len());
}
