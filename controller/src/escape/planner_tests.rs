use std::time::{Duration, Instant};

use super::*;

fn ball(x: f64, y: f64, z: f64, r: f64) -> Remembered {
    Remembered {
        center: [x, y, z],
        radius: r,
        last_seen: 0.0,
    }
}

/// A 20 × 14 × 8 m box, 1 m cells, 1 m clearance.
fn planner() -> Planner {
    let (lo, hi) = ([0.0, 0.0, 0.0], [20.0, 14.0, 8.0]);
    Planner::new(GridSpec::covering(&lo, &hi, 1.0), &lo, &hi, 1.0, 256)
}

/// A wall of balls across x = 10 that leaves one way around, at high y.
fn wall() -> Vec<Remembered> {
    let mut w = Vec::new();
    for y in 0..10 {
        for z in 0..9 {
            w.push(ball(10.0, y as f64, z as f64, 0.8));
        }
    }
    w
}

fn plan(p: &mut Planner, balls: &[Remembered], a: [f64; 3], b: [f64; 3]) -> PlanState {
    p.begin(balls, &a, &b);
    p.run(Instant::now() + Duration::from_secs(10))
}

/// Shortest path by exhaustive relaxation (Bellman–Ford) over every cell, with the
/// planner's own moves and rules: the reference the A* result must equal.
fn brute_force(p: &Planner) -> f64 {
    let n = p.spec.cells();
    let mut dist = vec![f64::INFINITY; n];
    dist[p.start] = 0.0;
    loop {
        let mut changed = false;
        for c in 0..n {
            if !dist[c].is_finite() || c == p.goal {
                continue;
            }
            let ci = p.spec.coords(c);
            for &(off, _) in &p.moves {
                let mut ni = [0usize; 3];
                let mut inside = true;
                for a in 0..3 {
                    let v = ci[a] as i64 + off[a] as i64;
                    inside &= v >= 0 && (v as usize) < p.spec.n[a];
                    ni[a] = v.max(0) as usize;
                }
                let nb = p.spec.index(ni);
                if !inside || !p.allowed(c, nb) {
                    continue;
                }
                let len = super::super::stall::dist(&p.spec.center(c), &p.spec.center(nb));
                if dist[c] + len < dist[nb] - 1e-12 {
                    dist[nb] = dist[c] + len;
                    changed = true;
                }
            }
        }
        if !changed {
            return dist[p.goal];
        }
    }
}

/// Every step of the path is a legal move between neighbours.
fn assert_path_legal(p: &Planner) {
    for w in p.path.windows(2) {
        let (a, b) = (w[0] as usize, w[1] as usize);
        let (ca, cb) = (p.spec.coords(a), p.spec.coords(b));
        assert!((0..3).all(|i| ca[i].abs_diff(cb[i]) <= 1), "not neighbours");
        assert!(p.allowed(a, b), "illegal move {a} → {b}");
    }
}

#[test]
fn astar_equals_brute_force_shortest_path_around_a_wall() {
    let mut p = planner();
    let balls = wall();
    assert_eq!(
        plan(&mut p, &balls, [3.5, 5.5, 4.5], [17.5, 5.5, 4.5]),
        PlanState::Found
    );
    let reference = brute_force(&p);
    assert!(reference.is_finite());
    assert!(
        (p.path_length() - reference).abs() < 1e-3,
        "A* {} vs brute force {reference}",
        p.path_length()
    );
    assert_path_legal(&p);
    // The detour keeps the clearance everywhere but at its ends.
    for i in 1..p.path_len() - 1 {
        let c = p.path[i] as usize;
        assert!(
            p.clearance_of(c) >= 1.0,
            "cell {c} too close: {}",
            p.clearance_of(c)
        );
    }
    // Around the wall's open end (y ≥ 10.8 + 1 m clearance).
    assert!((0..p.path_len()).any(|i| p.path_point(i)[1] > 11.0));
}

/// Starting inside the inflated zone (where a stalled vehicle sits), the path climbs
/// out, and still equals the brute-force shortest path.
#[test]
fn astar_climbs_out_of_the_inflated_zone() {
    let mut p = planner();
    let balls = [ball(10.0, 7.0, 4.0, 2.0)];
    assert_eq!(
        plan(&mut p, &balls, [7.5, 7.5, 4.5], [17.5, 7.5, 4.5]),
        PlanState::Found
    );
    assert!(p.clearance_of(p.start) < 1.0, "the start is in the zone");
    let reference = brute_force(&p);
    assert!(
        (p.path_length() - reference).abs() < 1e-3,
        "A* {} vs {reference}",
        p.path_length()
    );
    assert_path_legal(&p);
}

/// A wall across the whole box: no path, as the brute force finds.
#[test]
fn sealed_wall_has_no_path() {
    let mut p = planner();
    let mut balls = wall();
    for y in 10..15 {
        for z in 0..9 {
            balls.push(ball(10.0, y as f64, z as f64, 0.8));
        }
    }
    assert_eq!(
        plan(&mut p, &balls, [3.5, 5.5, 4.5], [17.5, 5.5, 4.5]),
        PlanState::NoPath
    );
    assert!(brute_force(&p).is_infinite());
}

/// With a deadline already passed each call does one chunk of work: the plan
/// resumes over calls and ends with the path of a single long call.
#[test]
fn plan_resumes_over_calls_with_the_same_result() {
    let balls = wall();
    let (a, b) = ([3.5, 5.5, 4.5], [17.5, 5.5, 4.5]);
    let mut once = planner();
    assert_eq!(plan(&mut once, &balls, a, b), PlanState::Found);
    let mut sliced = planner();
    sliced.begin(&balls, &a, &b);
    let mut calls = 0;
    while sliced.run(Instant::now()) == PlanState::InProgress {
        calls += 1;
        assert!(calls < 100_000);
    }
    assert!(calls > 2, "{calls}");
    assert_eq!(sliced.state(), PlanState::Found);
    assert_eq!(sliced.path, once.path);
}

/// A 2-D grid (one cell on the third axis) plans around a disc.
#[test]
fn planar_grid_plans_around_a_disc() {
    let (lo, hi) = ([0.0, 0.0], [20.0, 14.0]);
    let mut p = Planner::new(GridSpec::covering(&lo, &hi, 0.5), &lo, &hi, 0.5, 8);
    assert_eq!(p.moves.len(), 8);
    let balls = [ball(10.0, 7.0, 0.0, 3.0)];
    p.begin(&balls, &[2.0, 7.0], &[18.0, 7.0]);
    assert_eq!(
        p.run(Instant::now() + Duration::from_secs(10)),
        PlanState::Found
    );
    let reference = brute_force(&p);
    assert!((p.path_length() - reference).abs() < 1e-3);
    assert!(p.path_length() > 16.0);
}
