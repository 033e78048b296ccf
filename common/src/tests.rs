//! Contract tests: scenario fixtures and the wire layout against the ctypes mirror.

use std::mem::{align_of, offset_of, size_of};
use std::path::{Path, PathBuf};

use iceoryx2::prelude::ZeroCopySend;

use crate::msg::*;
use crate::scenario::Scenario;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn reference_scenarios_are_valid() {
    for name in ["ball_plate_t1", "ball_plate_t2", "uav_cluttered"] {
        let path = repo().join("scenarios").join(format!("{name}.toml"));
        let s = Scenario::load(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(s.name(), name);
    }
    let uav = Scenario::load(repo().join("scenarios/uav_cluttered.toml")).unwrap();
    assert_eq!(uav.plant.dims(), (12, 4, 4));
    assert_eq!(uav.controller.horizon, 50);
    assert!(uav.map_path().unwrap().is_file());
    let bp = Scenario::load(repo().join("scenarios/ball_plate_t2.toml")).unwrap();
    assert_eq!(bp.controller.target, vec![1.0, -0.25]);
    assert_eq!(bp.state_bounds().0[2], f64::NEG_INFINITY);
}

#[test]
fn fixtures_valid_and_invalid() {
    let dir = repo().join("scenarios/fixtures");
    let mut n_valid = 0;
    let mut n_invalid = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let fname = path.file_name().unwrap().to_string_lossy().into_owned();
        if fname.starts_with("valid-") {
            Scenario::load(&path).unwrap_or_else(|e| panic!("{fname} should be valid: {e}"));
            n_valid += 1;
        } else if fname.starts_with("invalid-") {
            let text = std::fs::read_to_string(&path).unwrap();
            let expect = text
                .lines()
                .next()
                .and_then(|l| l.strip_prefix("# expect-field: "))
                .unwrap_or_else(|| panic!("{fname}: first line must be `# expect-field: <field>`"))
                .trim()
                .to_string();
            let err = Scenario::load(&path).expect_err(&fname);
            let msg = err.to_string();
            match err.field() {
                Some(f) => assert_eq!(f, expect, "{fname}: {msg}"),
                None => {
                    let leaf = expect.rsplit('.').next().unwrap();
                    assert!(
                        msg.contains(leaf),
                        "{fname}: message should name `{leaf}`: {msg}"
                    );
                }
            }
            n_invalid += 1;
        }
    }
    assert!(
        n_valid >= 3 && n_invalid >= 10,
        "{n_valid} valid, {n_invalid} invalid"
    );
}

#[test]
fn errors_name_value() {
    let text = std::fs::read_to_string(repo().join("scenarios/ball_plate_t1.toml")).unwrap();
    let bad = text.replace("lambda = 0.99", "lambda = 1.5");
    let mut s = Scenario::parse(&bad, &repo().join("scenarios/x.toml")).unwrap();
    let e = s.validate().unwrap_err().to_string();
    assert!(e.contains("controller.lambda") && e.contains("1.5"), "{e}");
}

struct Layout {
    name: &'static str,
    type_name: &'static str,
    size: usize,
    align: usize,
    fields: Vec<(&'static str, usize)>,
}

macro_rules! layout {
    ($t:ty, $name:literal, [$($f:ident),*]) => {
        Layout {
            name: $name,
            // SAFETY: type_name only returns the static string given to #[type_name].
            type_name: unsafe { <$t as ZeroCopySend>::type_name() },
            size: size_of::<$t>(),
            align: align_of::<$t>(),
            fields: vec![$((stringify!($f), offset_of!($t, $f))),*],
        }
    };
}

fn layouts() -> Vec<Layout> {
    vec![
        layout!(
            State,
            "State",
            [seq, t_sim_ns, stamp_ns, token, dim, flags, x]
        ),
        layout!(
            Input,
            "Input",
            [
                seq,
                state_stamp_ns,
                stamp_ns,
                solve_ns,
                token,
                dim,
                status,
                u
            ]
        ),
        layout!(
            Obstacle,
            "Obstacle",
            [kind, source_id, center, radius, half_extents, matrix]
        ),
        layout!(
            ObstacleSet,
            "ObstacleSet",
            [seq, stamp_ns, token, count, overflow, items]
        ),
        layout!(SetPoint, "SetPoint", [stamp_ns, dim, reserved, y]),
        layout!(
            Telemetry,
            "Telemetry",
            [
                seq,
                stamp_ns,
                solve_ns,
                status,
                sqp_iters,
                qp_iters,
                n_obstacles,
                ny,
                flags,
                cost,
                cost_stage,
                cost_offset,
                cost_avoid,
                y_a,
                target
            ]
        ),
    ]
}

/// Pins sizes, alignments and type names: changing any of them is a wire break.
#[test]
fn wire_layout_pinned() {
    let pinned = [
        ("State", "tmpc::State", 168, 8),
        ("Input", "tmpc::Input", 112, 8),
        ("Obstacle", "tmpc::Obstacle", 136, 8),
        ("ObstacleSet", "tmpc::ObstacleSet", 4384, 8),
        ("SetPoint", "tmpc::SetPoint", 80, 8),
        ("Telemetry", "tmpc::Telemetry", 208, 8),
    ];
    let ls = layouts();
    for (l, (name, tn, size, align)) in ls.iter().zip(pinned) {
        assert_eq!(
            (l.name, l.type_name, l.size, l.align),
            (name, tn, size, align)
        );
    }
}

/// The ctypes mirror in `common/python/wire.py` has exactly the Rust layout.
#[test]
fn ctypes_mirror_matches() {
    let script = repo().join("common/python/wire.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .output()
        .expect("python3 must be installed to check the ctypes mirror");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for l in layouts() {
        let p = &py[l.name];
        assert_eq!(p["type_name"], l.type_name, "{}", l.name);
        assert_eq!(p["size"], l.size, "{} size", l.name);
        assert_eq!(p["align"], l.align, "{} align", l.name);
        assert_eq!(
            p["fields"].as_object().unwrap().len(),
            l.fields.len(),
            "{} field count",
            l.name
        );
        for (f, off) in &l.fields {
            assert_eq!(p["fields"][f], *off, "{}.{f} offset", l.name);
        }
    }
}

mod fuzz {
    //! Property test: the parser and validator never panic on generated
    //! scenario files, and every validation error names a field.
    use super::*;
    use proptest::prelude::*;

    fn base_lines() -> Vec<String> {
        let mut v = Vec::new();
        for name in ["ball_plate_t1", "uav_cluttered"] {
            let t = std::fs::read_to_string(repo().join("scenarios").join(format!("{name}.toml")))
                .unwrap();
            v.push(t);
        }
        v
    }

    fn value_strategy() -> impl Strategy<Value = String> {
        prop_oneof![
            any::<f64>().prop_map(|x| format!("{x:?}")),
            Just("nan".to_string()),
            Just("inf".to_string()),
            Just("-inf".to_string()),
            (-5i64..5).prop_map(|x| x.to_string()),
            Just("0".to_string()),
            Just("-1.0".to_string()),
            Just("\"zoh\"".to_string()),
            Just("\"bogus\"".to_string()),
            Just("true".to_string()),
            Just("[]".to_string()),
            proptest::collection::vec(-3.0f64..3.0, 0..14).prop_map(|v| format!("{v:?}")),
            proptest::collection::vec(proptest::collection::vec(-2.0f64..2.0, 0..4), 0..4)
                .prop_map(|v| format!("{v:?}")),
        ]
    }

    /// A mutation: (line index seed, kind, value).
    fn mutate(text: &str, muts: &[(usize, u8, String)]) -> String {
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        for (i, kind, val) in muts {
            if lines.is_empty() {
                break;
            }
            let i = i % lines.len();
            let line = lines[i].clone();
            match kind % 4 {
                // replace the value of a `key = value` line
                0 | 1 => {
                    if let Some((k, _)) = line.split_once('=')
                        && !line.trim_start().starts_with('#')
                        && !line.trim_start().starts_with('[')
                    {
                        lines[i] = format!("{k}= {val}");
                    }
                }
                // delete a line
                2 => {
                    lines.remove(i);
                }
                // duplicate a line elsewhere
                _ => {
                    let j = (i * 7 + 3) % lines.len();
                    lines.insert(j, line);
                }
            }
        }
        lines.join("\n")
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 3000, failure_persistence: None, .. ProptestConfig::default() })]
        #[test]
        fn generated_scenarios_never_panic(
            which in 0usize..2,
            muts in proptest::collection::vec((0usize..200, any::<u8>(), value_strategy()), 1..4),
        ) {
            let texts = base_lines();
            let text = mutate(&texts[which], &muts);
            let path = repo().join("scenarios").join("fuzz.toml");
            let res = std::panic::catch_unwind(|| {
                match Scenario::parse(&text, &path) {
                    Ok(mut s) => s.validate().map(|_| ()),
                    Err(e) => Err(e),
                }
            });
            prop_assert!(res.is_ok(), "panicked on:\n{}", text);
            if let Ok(Err(e)) = res {
                let msg = e.to_string();
                prop_assert!(!msg.is_empty());
                if let Some(f) = e.field() {
                    prop_assert!(!f.is_empty() && msg.contains(f), "{msg}");
                }
            }
        }
    }
}
