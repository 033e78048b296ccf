//! Unit tests of the service core: one test per rule of [`super::checks`], the
//! staleness and safe-stop behaviour, determinism.

use std::time::Duration;

use common::msg::{InputStatus, Obstacle, ObstacleSet, SetPoint, State, Telemetry};
use common::scenario::Scenario;
use common::token::RunToken;

use super::*;

fn scenario(name: &str, edit: impl Fn(String) -> String) -> Scenario {
    let path = crate::testing::scenario_path(name);
    let text = edit(std::fs::read_to_string(&path).unwrap());
    let mut s = Scenario::parse(&text, &path).unwrap();
    s.validate().unwrap();
    s
}

fn state(seq: u64, x: &[f64], ts: f64, now: u64) -> State {
    let mut st = State::new(seq, (seq as f64 * ts * 1e9) as u64, x);
    st.stamp_ns = now;
    st
}

const NOW: u64 = 1_000_000_000_000;

fn fresh(rt: &mut Runtime, st: &State, now: u64) -> bool {
    matches!(rt.on_state(st, now), Some(Answer::Fresh(..)))
}

/// The state totals are the sums of their kinds.
fn assert_state_sums(c: &Counters) {
    assert_eq!(
        c.rejected_states,
        c.rejected_states_foreign
            + c.rejected_states_malformed
            + c.rejected_states_sequence
            + c.rejected_states_clock,
        "{c:?}"
    );
    assert_eq!(
        c.rejected_obstacles,
        c.rejected_obstacles_foreign
            + c.rejected_obstacles_malformed
            + c.rejected_obstacles_future
            + c.rejected_obstacles_conflicting,
        "{c:?}"
    );
    assert_eq!(
        c.rejected_setpoints, c.rejected_setpoints_malformed,
        "{c:?}"
    );
}

#[test]
fn bad_states_are_rejected_and_counted_by_kind() {
    let s = scenario("ball_plate_t1.toml", |t| t);
    let mut rt = Runtime::new(&s).unwrap();
    rt.set_budget(Duration::from_secs(5));
    rt.set_token(RunToken::new(77));
    let x0 = s.plant.x0.clone();
    let own = |seq: u64, x: &[f64]| {
        let mut st = state(seq, x, 0.25, NOW);
        st.token = 77;
        st
    };
    let Some(Answer::Fresh(first, _)) = rt.on_state(&own(0, &x0), NOW) else {
        panic!("first state must be answered")
    };
    assert_eq!(first.seq, 0);
    // Foreign: another token, and none.
    for token in [0, 78] {
        let mut st = own(1, &x0);
        st.token = token;
        assert!(rt.on_state(&st, NOW).is_none());
    }
    // Malformed: NaN, ±inf, wrong dimension.
    let mut bad = x0.clone();
    for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        bad[3] = v;
        assert!(rt.on_state(&own(1, &bad), NOW).is_none());
    }
    assert!(rt.on_state(&own(1, &x0[..6]), NOW).is_none());
    // Clock: t_sim_ns off seq·Ts by more than 1 µs, a send stamp in the future.
    let mut off = own(1, &x0);
    off.t_sim_ns += 5_000;
    assert!(rt.on_state(&off, NOW).is_none());
    let mut future = own(1, &x0);
    future.stamp_ns = NOW + 10_000_000_000;
    assert!(rt.on_state(&future, NOW).is_none());
    let c = *rt.counters();
    assert_eq!(
        (
            c.rejected_states_foreign,
            c.rejected_states_malformed,
            c.rejected_states_clock
        ),
        (2, 4, 2)
    );
    // A duplicate of the answered state gets the same answer.
    match rt.on_state(&own(0, &x0), NOW) {
        Some(Answer::Duplicate(i)) => assert_eq!(i.u, first.u),
        other => panic!("expected duplicate, got {other:?}"),
    }
    // The loop continues with good data; then a sequence going backwards is rejected.
    assert!(fresh(&mut rt, &own(1, &x0), NOW));
    assert!(fresh(&mut rt, &own(2, &x0), NOW));
    assert!(rt.on_state(&own(1, &x0), NOW).is_none());
    assert_eq!(rt.counters().rejected_states_sequence, 1);
    assert_eq!(rt.counters().rejected_states, 9);
    assert_eq!(rt.counters().steps, 3);
    assert_state_sums(rt.counters());
    // A restarted plant starts again at seq 0, t = 0: accepted as a new run.
    assert!(fresh(&mut rt, &own(0, &x0), NOW));
    assert_eq!(rt.counters().plant_restarts, 1);
    assert!(fresh(&mut rt, &own(1, &x0), NOW));
}

/// A forged far-ahead sequence number is never adopted: the plant's own states go
/// on being answered. A jump is accepted only once the plant's clock allows it
/// (lockstep: one lockstep timeout per skipped sample; realtime: Ts), and the
/// skipped states are counted as missed.
#[test]
fn sequence_jumps_need_the_time_the_plant_needs() {
    for mode in ["lockstep", "realtime"] {
        let s = scenario("ball_plate_t1.toml", |t| {
            t.replace("mode = \"lockstep\"", &format!("mode = \"{mode}\""))
        });
        let mut rt = Runtime::new(&s).unwrap();
        rt.set_budget(Duration::from_secs(5));
        let x0 = s.plant.x0.clone();
        assert!(fresh(&mut rt, &state(0, &x0, 0.25, NOW), NOW));
        let forged = 1_000_000_000u64;
        assert!(
            rt.on_state(&state(forged, &x0, 0.25, NOW), NOW).is_none(),
            "{mode}"
        );
        for k in 1..5 {
            assert!(
                fresh(&mut rt, &state(k, &x0, 0.25, NOW), NOW),
                "{mode} k={k}"
            );
        }
        // Two samples skipped right away: too early in both modes.
        assert!(
            rt.on_state(&state(7, &x0, 0.25, NOW), NOW).is_none(),
            "{mode}"
        );
        assert_eq!(rt.counters().rejected_states_sequence, 2, "{mode}");
        // After the time the plant needs for them, accepted and counted as missed.
        let wait = if mode == "lockstep" {
            2 * 2_000_000_000
        } else {
            2 * 250_000_000
        };
        let later = NOW + wait;
        assert!(fresh(&mut rt, &state(7, &x0, 0.25, later), later), "{mode}");
        assert_eq!(rt.counters().missed_states, 2, "{mode}");
        assert!(fresh(&mut rt, &state(8, &x0, 0.25, later), later), "{mode}");
        assert_state_sums(rt.counters());
    }
}

/// A state adopted wrongly (here a forged restart of an unsupervised run) cannot
/// lock the plant out: after a consistent run of RESYNC_RUN of its states the
/// sequence is re-anchored on them.
#[test]
fn a_consistent_run_of_rejected_states_reanchors_the_sequence() {
    let s = scenario("ball_plate_t1.toml", |t| t);
    let mut rt = Runtime::new(&s).unwrap();
    rt.set_budget(Duration::from_secs(5));
    let x0 = s.plant.x0.clone();
    for k in 0..=500 {
        assert!(fresh(&mut rt, &state(k, &x0, 0.25, NOW), NOW));
    }
    assert!(
        fresh(&mut rt, &state(0, &x0, 0.25, NOW), NOW),
        "forged restart"
    );
    assert!(rt.on_state(&state(501, &x0, 0.25, NOW), NOW).is_none());
    assert!(
        rt.on_state(&state(501, &x0, 0.25, NOW), NOW).is_none(),
        "re-published"
    );
    assert!(rt.on_state(&state(502, &x0, 0.25, NOW), NOW).is_none());
    assert!(fresh(&mut rt, &state(503, &x0, 0.25, NOW), NOW));
    assert!(fresh(&mut rt, &state(504, &x0, 0.25, NOW), NOW));
    let c = rt.counters();
    assert_eq!((c.sequence_resyncs, c.rejected_states_sequence), (1, 3));
    // One absurd number alone never re-anchors.
    for _ in 0..5 {
        assert!(rt.on_state(&state(1 << 40, &x0, 0.25, NOW), NOW).is_none());
    }
    assert!(fresh(&mut rt, &state(505, &x0, 0.25, NOW), NOW));
}

/// Obstacle sets must carry the token, be valid and answer an accepted state: a
/// far-future set (another epoch, a forgery) is rejected and counted and never
/// displaces the sensor's; a second different set for a state is rejected; a
/// restart forgets the old run's set.
#[test]
fn obstacle_sets_answer_accepted_states_only() {
    let s = scenario("uav_cluttered.toml", |t| {
        t.replace("horizon = 50", "horizon = 10")
    });
    let mut rt = Runtime::new(&s).unwrap();
    rt.set_budget(Duration::from_secs(5));
    rt.set_token(RunToken::new(5));
    let x0 = s.plant.x0.clone();
    let st = |k: u64| {
        let mut m = state(k, &x0, 0.01, NOW);
        m.token = 5;
        m
    };
    let set = |k: u64, n: u32| {
        let mut m = ObstacleSet {
            seq: k,
            count: n,
            token: 5,
            ..Default::default()
        };
        for i in 0..n as usize {
            m.items[i] = Obstacle::sphere([-15.0 + i as f64, -12.0, 1.0], 2.0);
        }
        m
    };
    for k in 0..3 {
        assert!(fresh(&mut rt, &st(k), NOW));
    }
    // Future by far: rejected, counted; the real set for state 2 is then taken.
    assert!(!rt.on_obstacles(&set(1_000_000_000_000, 0), NOW));
    assert_eq!(rt.counters().rejected_obstacles_future, 1);
    assert!(rt.on_obstacles(&set(2, 1), NOW));
    assert_eq!(rt.obstacles_seq(), Some(2));
    // Foreign (token 0 from a stray tool): rejected even for the current state.
    let mut foreign = set(2, 0);
    foreign.token = 0;
    assert!(!rt.on_obstacles(&foreign, NOW));
    assert_eq!(rt.counters().rejected_obstacles_foreign, 1);
    // A second, different set for state 2 is rejected; the same one again is not.
    let mut own_empty = set(2, 0);
    own_empty.token = 5;
    assert!(!rt.on_obstacles(&own_empty, NOW));
    assert_eq!(rt.counters().rejected_obstacles_conflicting, 1);
    assert!(!rt.on_obstacles(&set(2, 1), NOW));
    assert_eq!(rt.counters().rejected_obstacles, 3);
    // One sample ahead: held until state 3 is accepted, then used.
    assert!(!rt.on_obstacles(&set(3, 2), NOW));
    let Some(Answer::Fresh(_, tel)) = rt.on_state(&st(3), NOW) else {
        panic!()
    };
    assert_eq!((rt.obstacles_seq(), tel.n_obstacles), (Some(3), 2));
    // A plant restart forgets the old run's set: the new run's set 0 is taken.
    for k in 4..100 {
        assert!(fresh(&mut rt, &st(k), NOW));
    }
    assert!(rt.on_obstacles(&set(99, 1), NOW));
    assert!(fresh(&mut rt, &st(0), NOW));
    assert_eq!(rt.counters().plant_restarts, 1);
    assert_eq!(rt.obstacles_seq(), None);
    assert!(rt.on_obstacles(&set(0, 1), NOW));
    assert_eq!(rt.obstacles_seq(), Some(0));
    assert!(fresh(&mut rt, &st(1), NOW));
    assert_eq!(rt.last_staleness(), 1);
    assert_state_sums(rt.counters());
}

#[test]
fn setpoints_validated_projected_and_schedule_applied() {
    let s = scenario("ball_plate_t1.toml", |t| {
        t.replace(
            "target = [-0.85, 0.60]",
            "target = [-0.85, 0.60]\nschedule = [{ t_s = 0.5, target = [0.1, 0.2] }]",
        )
    });
    let mut rt = Runtime::new(&s).unwrap();
    assert!(!rt.on_setpoint(&SetPoint::new(&[1.0]), NOW));
    assert!(!rt.on_setpoint(&SetPoint::new(&[f64::NAN, 0.0]), NOW));
    assert!(!rt.on_setpoint(&SetPoint::new(&[1.7e308, -1.7e308]), NOW));
    assert_eq!(rt.counters().rejected_setpoints, 3);
    assert_eq!(rt.counters().rejected_setpoints_malformed, 3);
    assert_eq!(rt.target(), &[-0.85, 0.60]);
    // The plate is [-2, 2]²: the box enlarged by its width is [-6, 6]².
    assert_eq!(rt.output_box().lo, vec![-6.0, -6.0]);
    assert_eq!(rt.output_box().hi, vec![6.0, 6.0]);
    assert!(rt.on_setpoint(&SetPoint::new(&[1e6, -1e6]), NOW));
    assert_eq!(rt.target(), &[6.0, -6.0]);
    assert_eq!(rt.counters().setpoints_projected, 1);
    assert!(rt.on_setpoint(&SetPoint::new(&[0.3, -0.1]), NOW));
    assert_eq!(rt.target(), &[0.3, -0.1]);
    assert_eq!(rt.counters().setpoints_projected, 1);
    let x0 = s.plant.x0.clone();
    rt.on_state(&state(1, &x0, 0.25, NOW), NOW);
    assert_eq!(rt.target(), &[0.3, -0.1]);
    let Some(Answer::Fresh(_, tel)) = rt.on_state(&state(2, &x0, 0.25, NOW), NOW) else {
        panic!()
    };
    assert_eq!(
        rt.target(),
        &[0.1, 0.2],
        "schedule entry at 0.5 s applies at k=2"
    );
    assert_eq!(&tel.target[..2], &[0.1, 0.2]);
}

/// The UAV's output box is the map (the position bounds of Z) and the yaw range,
/// each enlarged by its own width; a far target is projected and the step stays sane.
#[test]
fn uav_far_setpoint_is_projected_and_solved() {
    let s = scenario("uav_cluttered.toml", |t| {
        t.replace("horizon = 50", "horizon = 10")
    });
    let mut rt = Runtime::new(&s).unwrap();
    rt.set_budget(Duration::from_secs(5));
    let b = rt.output_box().clone();
    assert_eq!(&b.lo[..3], &[-72.0, -45.0, -20.0]);
    assert_eq!(&b.hi[..3], &[72.0, 45.0, 40.0]);
    assert!(rt.on_setpoint(&SetPoint::new(&[1e6, 1e6, 1e6, 0.0]), NOW));
    assert_eq!(rt.target(), &[72.0, 45.0, 40.0, 0.0]);
    let x0 = s.plant.x0.clone();
    let Some(Answer::Fresh(i, tel)) = rt.on_state(&state(0, &x0, 0.01, NOW), NOW) else {
        panic!()
    };
    assert!(i.values().iter().all(|u| u.is_finite()), "{i:?}");
    assert!(tel.cost.is_finite() && tel.y_a.iter().all(|v| v.is_finite()));
}
/// A runtime (5 s budget) that has received one valid set, seq 0 (held until state 0
/// is accepted): one sphere.
fn runtime_with_one_sphere(s: &Scenario) -> (Runtime, ObstacleSet) {
    let mut rt = Runtime::new(s).unwrap();
    rt.set_budget(Duration::from_secs(5));
    let mut set = ObstacleSet {
        seq: 0,
        count: 1,
        ..Default::default()
    };
    set.items[0] = Obstacle::sphere([-15.0, -12.0, 1.0], 2.0);
    // Ahead of every accepted state: held, and used once state 0 is accepted.
    assert!(!rt.on_obstacles(&set, NOW));
    assert_eq!(rt.counters().rejected_obstacles, 0);
    (rt, set)
}

/// In realtime the scan of the previous sample is the freshest a step can have:
/// it is not counted (nor flagged) as stale; older sets are. In lockstep any
/// set older than the state is.
#[test]
fn staleness_counts_beyond_the_pipeline_lag() {
    for (mode, expect) in [
        ("realtime", [false, false, true, true]),
        ("lockstep", [false, true, true, true]),
    ] {
        let s = scenario("uav_cluttered.toml", |t| {
            t.replace("horizon = 50", "horizon = 10")
                .replace("budget_ms = 40.0", "budget_ms = 6.0")
                .replace("mode = \"lockstep\"", &format!("mode = \"{mode}\""))
        });
        let (mut rt, _) = runtime_with_one_sphere(&s);
        let x0 = s.plant.x0.clone();
        for (k, &stale) in expect.iter().enumerate() {
            match rt.on_state(&state(k as u64, &x0, 0.01, NOW), NOW) {
                Some(Answer::Fresh(_, tel)) => assert_eq!(
                    tel.flags & Telemetry::FLAG_STALE_OBSTACLES != 0,
                    stale,
                    "{mode}, set 0 at state {k}"
                ),
                other => panic!("{other:?}"),
            }
        }
        let n = expect.iter().filter(|s| **s).count() as u64;
        assert_eq!(rt.counters().stale_steps, n, "{mode}");
    }
}

#[test]
fn bad_obstacles_rejected_and_staleness_leads_to_safe_stop() {
    let s = scenario("uav_cluttered.toml", |t| {
        t.replace("horizon = 50", "horizon = 10").replace(
            "[controller.avoidance]",
            "obstacle_staleness_limit = 3\n\n[controller.avoidance]",
        )
    });
    let (mut rt, set) = runtime_with_one_sphere(&s);
    let mut bad = set;
    bad.seq = 1;
    bad.items[0].radius = -1.0;
    assert!(!rt.on_obstacles(&bad, NOW));
    bad.items[0] = Obstacle::sphere([f64::NAN, 0.0, 0.0], 1.0);
    assert!(!rt.on_obstacles(&bad, NOW));
    bad.count = 99;
    assert!(!rt.on_obstacles(&bad, NOW));
    assert_eq!(rt.counters().rejected_obstacles, 3);
    assert_eq!(rt.counters().rejected_obstacles_malformed, 3);
    let x0 = s.plant.x0.clone();
    let mut statuses = Vec::new();
    for k in 0..6 {
        match rt.on_state(&state(k, &x0, 0.01, NOW), NOW) {
            Some(Answer::Fresh(i, tel)) => {
                let st = InputStatus::from_u32(i.status).unwrap();
                if st != InputStatus::SafeStop {
                    assert_eq!(tel.n_obstacles, 1, "the sensed sphere is used (k={k})");
                }
                statuses.push(st);
            }
            other => panic!("{other:?}"),
        }
    }
    // Stale by 0..=3 → still controlling; by 4, 5 → safe_stop (limit 3).
    assert!(
        statuses[..4].iter().all(|s| *s != InputStatus::SafeStop),
        "{statuses:?}"
    );
    assert!(
        statuses[4..].iter().all(|s| *s == InputStatus::SafeStop),
        "{statuses:?}"
    );
    assert_eq!(rt.counters().safe_stops, 2);

    // The safe stop is the terminal law about the last artificial steady state:
    // started moving at 1 m/s, the (linear-model) quadrotor is brought to rest
    // near x_a instead of drifting under the open-loop hover input.
    let d = rt.ctrl.design().clone();
    let nu = d.nu;
    let mut x = x0.clone();
    x[6] += 1.0;
    x[7] += 0.5;
    let speed = |x: &[f64]| (x[6] * x[6] + x[7] * x[7] + x[8] * x[8]).sqrt();
    let v0 = speed(&x);
    for k in 6..1006u64 {
        let u = match rt.on_state(&state(k, &x, 0.01, NOW), NOW) {
            Some(Answer::Fresh(i, _)) => {
                assert_eq!(InputStatus::from_u32(i.status), Some(InputStatus::SafeStop));
                i.u[..nu].to_vec()
            }
            other => panic!("{other:?}"),
        };
        x = d.predict(&x, &u);
    }
    let err: f64 = x
        .iter()
        .zip(&rt.safe_x)
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        .sqrt();
    eprintln!(
        "safe stop: speed {v0:.3} -> {:.4} m/s, |x - x_a| = {err:.3}",
        speed(&x)
    );
    assert!(speed(&x) < 0.05 * v0, "speed {} after 10 s", speed(&x));
    assert!(err < 0.5, "|x - x_a| = {err}");
}

/// Same inputs and the same (mock) clock give bit-identical answers.
#[test]
fn deterministic_under_mock_clock() {
    let s = scenario("ball_plate_t1.toml", |t| t);
    let run = || {
        let mut rt = Runtime::new(&s).unwrap();
        rt.set_budget(Duration::from_secs(10));
        let mut x = s.plant.x0.clone();
        let mut us = Vec::new();
        for k in 0..12u64 {
            let now = NOW + k * 250_000_000;
            let Some(Answer::Fresh(i, _)) = rt.on_state(&state(k, &x, 0.25, now), now) else {
                panic!()
            };
            us.push(i.u);
            // A crude deterministic plant: integrate the input into the plate rates.
            x[6] += 0.25 * i.u[0];
            x[7] += 0.25 * i.u[1];
            x[2] += 0.25 * x[6];
            x[3] += 0.25 * x[7];
        }
        us
    };
    assert_eq!(run(), run());
}

/// `cut_streak_max` is the longest run of consecutive answers without a
/// converged plan, counted from the answers' own statuses: a budget no QP fits
/// in, then a generous one, then the tight one again.
#[test]
fn the_longest_run_of_cut_steps_is_counted() {
    let s = scenario("ball_plate_t1.toml", |t| t);
    let mut rt = Runtime::new(&s).unwrap();
    let x = s.plant.x0.clone();
    let mut statuses = Vec::new();
    for (k, budget) in [(0..6u64, 1u64), (6..10, 5_000_000_000), (10..13, 1)]
        .into_iter()
        .flat_map(|(r, b)| r.map(move |k| (k, b)))
    {
        rt.set_budget(Duration::from_nanos(budget));
        let now = NOW + k * 250_000_000;
        let Some(Answer::Fresh(i, _)) = rt.on_state(&state(k, &x, 0.25, now), now) else {
            panic!("state {k} not answered")
        };
        statuses.push(InputStatus::from_u32(i.status).unwrap());
    }
    let (mut run, mut longest) = (0u64, 0u64);
    for st in &statuses {
        match st {
            InputStatus::Optimal => run = 0,
            InputStatus::IterationLimit | InputStatus::DeadlineFallback => {
                run += 1;
                longest = longest.max(run);
            }
            InputStatus::SafeStop => {}
        }
    }
    // the tight budget cuts every step, the generous one converges
    assert!(longest >= 5, "{statuses:?}");
    assert!(
        statuses[6..10].contains(&InputStatus::Optimal),
        "{statuses:?}"
    );
    assert_eq!(rt.counters().cut_streak_max, longest, "{statuses:?}");
}
