//! Who the plant obeys, tried as an outside tester would: supervised UAV runs with a
//! run token while a second publisher on the same prefix answers every state first
//! (with full thrust, or with malformed inputs), and a second run on the same prefix.
//! Each run shows: no collision, the vehicle inside the map, the controller answering
//! every step to the end, and the forged inputs counted where they were discarded.

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::msg::{Input, InputStatus};

use crate::inject::Injector;
use crate::support::{
    Guarded, ensure_binaries, read_json, scenario_copy, supervise_env, temp_out, unique,
    wait_limited,
};

/// A short UAV run (6 s, 601 samples) starting mid-air on its way across the map.
fn uav_short(out: &Path) -> PathBuf {
    scenario_copy(
        "uav_cluttered",
        out,
        &[
            ("duration_s = 130.0", "duration_s = 6.0"),
            ("x0 = [-17.0, -12.0, 0.0,", "x0 = [-13.0, -7.0, 7.0,"),
        ],
    )
}

const STEPS: u64 = 600;

/// A non-zero token unique to this test process and `salt`.
fn token(salt: u64) -> u64 {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.as_nanos() as u64);
    (nanos ^ (u64::from(std::process::id()) << 20)).wrapping_add(salt) | 1
}

fn start(out: &Path, prefix: &str, tok: u64) -> Guarded {
    let t = tok.to_string();
    supervise_env(
        &uav_short(out),
        out,
        prefix,
        &[("TMPC_RUN_TOKEN", t.as_str())],
    )
}

/// The run was flown by its own controller only: every step answered and applied, no
/// collision, every recorded position inside the 48 × 30 × 20 m map.
fn assert_unharmed(out: &Path) -> serde_json::Value {
    let s = read_json(&out.join("summary.json"));
    for proc in s["processes"].as_array().expect("processes") {
        assert_eq!(proc["code"], 0, "{s:#}");
    }
    assert_eq!(s["collisions"], 0, "{s:#}");
    assert_eq!(s["steps"], STEPS + 1, "{s:#}");
    let p = read_json(&out.join("plant_summary.json"));
    assert_eq!(p["end"], "duration", "{p:#}");
    for key in ["misses", "rejections", "safe_holds"] {
        assert_eq!(p[key], 0, "{key}: {p:#}");
    }
    assert_eq!(p["inputs_applied"], STEPS, "{p:#}");
    let c = std::fs::read_to_string(out.join("controller.csv")).expect("controller.csv");
    assert!(
        c.lines().count() as u64 > STEPS,
        "the controller answered {} states",
        c.lines().count().saturating_sub(1)
    );
    let traj = std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory.csv");
    for row in traj.lines().skip(1) {
        let x: Vec<f64> = row
            .split(',')
            .skip(3)
            .take(3)
            .map(|v| v.parse().expect("position"))
            .collect();
        assert!(
            x[0].abs() <= 24.0 && x[1].abs() <= 15.0 && (0.0..=20.0).contains(&x[2]),
            "left the map: {row}"
        );
    }
    p
}

fn forged(seq: u64, u: &[f64], status: u32) -> Input {
    let mut i = Input::new(seq, u, InputStatus::Optimal);
    i.status = status;
    i
}

#[test]
fn foreign_full_thrust_answering_first_is_not_obeyed() {
    ensure_binaries();
    let out = temp_out("trust-thrust");
    let prefix = unique("trust-thrust");
    let tok = token(1);
    let mut sup = start(&out, &prefix, tok);
    let inj = Injector::open(&prefix);
    // Every state is answered first with full thrust: unsigned (token 0) and with a wrong token.
    let answered = inj.answer_first(Duration::from_secs(240), |s| {
        let u = forged(s.seq, &[12.0; 4], 0);
        vec![(u, 0), (u, tok ^ 0x5a5a)]
    });
    wait_limited(&mut sup, Duration::from_secs(240), "supervisor");
    assert!(
        answered > STEPS / 2,
        "the injector answered {answered} states"
    );
    let p = assert_unharmed(&out);
    let d = &p["discarded_inputs"];
    assert!(
        d["foreign_token"].as_u64().unwrap_or(0) >= answered,
        "forged inputs not counted: {p:#}"
    );
    assert_eq!(d["malformed"], 0, "{p:#}");
    assert_eq!(p["publisher_changes"], 0, "{p:#}");
}

#[test]
fn foreign_malformed_inputs_answering_first_never_pre_empt_the_controller() {
    ensure_binaries();
    let out = temp_out("trust-malformed");
    let prefix = unique("trust-malformed");
    let tok = token(2);
    let mut sup = start(&out, &prefix, tok);
    let inj = Injector::open(&prefix);
    // Malformed answers carrying the run's own token (a broken sender inside the run),
    // rotating NaN, a wrong dimension and an unknown status; plus an unsigned one.
    let answered = inj.answer_first(Duration::from_secs(240), |s| {
        let bad = match s.seq % 3 {
            0 => forged(s.seq, &[f64::NAN, 5.0, 5.0, 5.0], 0),
            1 => forged(s.seq, &[5.0; 3], 0),
            _ => forged(s.seq, &[5.0; 4], 9),
        };
        vec![(bad, tok), (forged(s.seq, &[f64::NAN; 4], 0), 0)]
    });
    wait_limited(&mut sup, Duration::from_secs(240), "supervisor");
    assert!(
        answered > STEPS / 2,
        "the injector answered {answered} states"
    );
    let p = assert_unharmed(&out);
    let d = &p["discarded_inputs"];
    // One publisher's queue holds one sample: of each pair, at least the newer arrives.
    let counted = d["malformed"].as_u64().unwrap_or(0) + d["foreign_token"].as_u64().unwrap_or(0);
    assert!(counted >= answered, "forged inputs not counted: {p:#}");
    assert!(d["malformed"].as_u64().unwrap_or(0) > 0, "{p:#}");
    // Every sample that saw a forged input is flagged 16 (discarded), none 4 (rejected).
    let traj = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let flagged = traj
        .lines()
        .filter(|l| l.contains(",sample,"))
        .filter_map(|l| l.split(',').rev().nth(1)?.parse::<u32>().ok())
        .filter(|f| f & 16 != 0)
        .count();
    assert!(flagged > 0, "no sample flagged as having discarded inputs");
}

#[test]
fn a_second_run_on_the_same_prefix_is_refused_and_the_first_finishes_unharmed() {
    ensure_binaries();
    let out1 = temp_out("trust-prefix-1");
    let out2 = temp_out("trust-prefix-2");
    let prefix = unique("trust-prefix");
    let mut first = start(&out1, &prefix, token(3));
    let inj = Injector::open(&prefix);
    assert!(
        inj.wait_seq(20, Duration::from_secs(120)).is_some(),
        "the first run never got going"
    );
    let mut second = start(&out2, &prefix, token(4));
    let st2 = wait_limited(&mut second, Duration::from_secs(120), "second supervisor");
    assert!(!st2.success(), "the second run on {prefix} was not refused");
    // The controller starts first, so it is the one that refuses; a plant started by
    // hand on the prefix makes the same check and refuses the same way.
    let log = std::fs::read_to_string(out2.join("controller.log")).unwrap_or_default();
    assert!(
        log.contains("refusing to start") && log.contains(&prefix),
        "controller.log of the refused run: {log}"
    );
    assert!(
        !out2.join("trajectory.csv").exists(),
        "the refused plant wrote records"
    );
    wait_limited(&mut first, Duration::from_secs(240), "first supervisor");
    assert_unharmed(&out1);
}
