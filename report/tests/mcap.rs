//! `run.mcap` from `tmpc-report` on synthetic records, read back with the `mcap` crate:
//! every topic present with its Foxglove or `tmpc.*` schema, one message per CSV row,
//! log times never decreasing (per topic and over the whole file), the scene built from
//! the scenario's map (boxes) or plate (ellipses); a sensor run without `obstacles.csv`
//! still gets the file; `--no-mcap` writes none.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use report::mcap::readback::read_topics;
use serde_json::Value;

fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../scenarios/{name}.toml"))
}

fn run_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tmpc-report-mcap-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create run dir");
    d
}

/// `n` steps of `subs` substeps each (the last sample without input), one controller row
/// per step, and (with `sensed`) one obstacle set per step with k mod 3 spheres.
fn write_records(
    dir: &Path,
    n: usize,
    (nx, nu, ny): (usize, usize, usize),
    subs: usize,
    sensed: bool,
) {
    let ts = 0.01;
    let mut t = String::from("t,kind,seq");
    (0..nx).for_each(|i| write!(t, ",x{i}").unwrap());
    (0..nu).for_each(|i| write!(t, ",u{i}").unwrap());
    t.push_str(",input_seq,flags,latency_us\n");
    let mut c = String::from("seq,t,status,solve_us,n_obstacles");
    (0..ny).for_each(|i| write!(c, ",y_a{i}").unwrap());
    (0..ny).for_each(|i| write!(c, ",target{i}").unwrap());
    c.push('\n');
    let mut o = String::from("seq,count,overflow,cx,cy,cz,r\n");
    for k in 0..=n {
        for j in 0..subs {
            if k == n && j > 0 {
                break;
            }
            let time = (k as f64 + j as f64 / subs as f64) * ts;
            write!(t, "{time},{},{k}", if j == 0 { "sample" } else { "sub" }).unwrap();
            (0..nx).for_each(|i| write!(t, ",{}", 0.01 * (i + k) as f64).unwrap());
            if k < n {
                (0..nu).for_each(|_| t.push_str(",0.1"));
                writeln!(t, ",{k},0,{}", if j == 0 { "100.0" } else { "" }).unwrap();
            } else {
                (0..nu).for_each(|_| t.push(','));
                t.push_str(",,0,\n");
            }
        }
        if k < n {
            write!(c, "{k},{:.6},optimal,50.0,{}", k as f64 * ts, k % 3).unwrap();
            (0..2 * ny).for_each(|i| write!(c, ",{}", 0.1 * i as f64).unwrap());
            c.push('\n');
            write!(o, "{k},{},0", k % 3).unwrap();
            (0..k % 3).for_each(|s| write!(o, ",{s},1,2,0.5").unwrap());
            o.push('\n');
        }
    }
    std::fs::write(dir.join("trajectory.csv"), t).expect("write trajectory.csv");
    std::fs::write(dir.join("controller.csv"), c).expect("write controller.csv");
    if sensed {
        std::fs::write(dir.join("obstacles.csv"), o).expect("write obstacles.csv");
    }
    std::fs::write(dir.join("plant_summary.json"), "{\"misses\": 0}\n").expect("plant summary");
}

fn report(scenario: &Path, dir: &Path, extra: &[&str]) -> Value {
    let st = Command::new(env!("CARGO_BIN_EXE_tmpc-report"))
        .arg("--scenario")
        .arg(scenario)
        .arg("--out")
        .arg(dir)
        .args(["--process", "plant-sim=0", "--no-plots"])
        .args(extra)
        .output()
        .expect("run tmpc-report");
    assert!(st.status.code().is_some_and(|c| c < 2), "{st:?}");
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json written");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// The file's messages in file order: (topic, log time, JSON).
fn messages(path: &Path) -> Vec<(String, u64, Value)> {
    let bytes = std::fs::read(path).expect("read run.mcap");
    mcap::MessageStream::new(&bytes)
        .expect("an MCAP file")
        .map(|m| {
            let m = m.expect("a message");
            let v = serde_json::from_slice(&m.data).expect("JSON");
            (m.channel.topic.clone(), m.log_time, v)
        })
        .collect()
}

fn check(dir: &Path, n: usize, subs: usize, sensed: bool) -> Vec<(String, u64, Value)> {
    let topics = read_topics(&dir.join("run.mcap")).expect("read back");
    let mut want = vec![
        ("/state", "tmpc.State", n * subs + 1),
        ("/input", "tmpc.Input", n),
        ("/tf", "foxglove.FrameTransform", n + 1),
        ("/telemetry", "tmpc.Telemetry", n),
        ("/scene/setpoints", "foxglove.SceneUpdate", n),
        ("/scene/map", "foxglove.SceneUpdate", 1),
        ("/scene/vehicle", "foxglove.SceneUpdate", 1),
        ("/scene/path", "foxglove.SceneUpdate", 1),
    ];
    if sensed {
        want.push(("/scene/obstacles", "foxglove.SceneUpdate", n));
    }
    assert_eq!(topics.len(), want.len(), "{topics:#?}");
    for (topic, schema, count) in want {
        let t = &topics[topic];
        assert_eq!(t.schema, schema, "{topic}");
        assert_eq!(t.count, count as u64, "{topic}");
        assert!(t.monotonic, "{topic}");
        assert_eq!(t.message_encoding, "json");
    }
    let all = messages(&dir.join("run.mcap"));
    assert!(
        all.windows(2).all(|w| w[0].1 <= w[1].1),
        "file order is log-time order"
    );
    all
}

#[test]
fn uav_records_give_every_topic_with_the_maps_boxes_and_the_sensed_spheres() {
    let dir = run_dir("uav");
    let n = 50;
    write_records(&dir, n, (12, 4, 4), 2, true);
    let s = report(&scenario("uav_cluttered"), &dir, &[]);
    assert!(
        !s["reasons"].to_string().contains("run.mcap"),
        "{}",
        s["reasons"]
    );
    let all = check(&dir, n, 2, true);
    let map = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/maps/cluttered.json"),
    )
    .unwrap();
    let map: Value = serde_json::from_str(&map).unwrap();
    let boxes = map["obstacles"].as_array().unwrap().len();
    let scene = |topic: &'static str| {
        all.iter()
            .filter(move |m| m.0 == topic)
            .map(|m| &m.2["entities"][0])
    };
    let geo = scene("/scene/map").next().unwrap();
    let drawn = geo["cubes"].as_array().unwrap().len() + geo["spheres"].as_array().unwrap().len();
    assert_eq!(drawn, boxes, "one primitive per map obstacle");
    assert_eq!(
        geo["lines"][0]["points"].as_array().unwrap().len(),
        24,
        "the bounds' edges"
    );
    // The sensed set k holds k mod 3 spheres of radius 0.5 (diameter 1).
    for (k, e) in scene("/scene/obstacles").enumerate() {
        let sp = e["spheres"].as_array().unwrap();
        assert_eq!(sp.len(), k % 3, "set {k}");
        assert!(sp.iter().all(|s| s["size"]["x"] == 1.0));
    }
    // The quadrotor's arms follow its frame.
    let v = scene("/scene/vehicle").next().unwrap();
    assert_eq!(
        (v["frame_id"].as_str(), v["frame_locked"].as_bool()),
        (Some("vehicle"), Some(true))
    );
    assert_eq!(v["cubes"].as_array().unwrap().len(), 2);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn ball_plate_records_draw_the_plate_and_no_obstacles_topic() {
    let dir = run_dir("plate");
    let n = 30;
    write_records(&dir, n, (8, 2, 2), 20, false);
    report(&scenario("ball_plate_t1"), &dir, &[]);
    let all = check(&dir, n, 20, false);
    let geo = &all.iter().find(|m| m.0 == "/scene/map").unwrap().2["entities"][0];
    let loops = geo["lines"].as_array().unwrap();
    assert_eq!(loops.len(), 2, "the plate's two ellipses Y1, Y2");
    assert!(
        loops
            .iter()
            .all(|l| l["type"] == 1 && l["points"].as_array().unwrap().len() > 100)
    );
    // /state carries the output y = the ball's position; /telemetry every column.
    let st = &all.iter().find(|m| m.0 == "/state").unwrap().2;
    assert_eq!(st["y"].as_array().unwrap().len(), 2);
    let tel = &all.iter().find(|m| m.0 == "/telemetry").unwrap().2;
    assert_eq!(tel["status"], "optimal");
    assert_eq!(tel["y_a"].as_array().unwrap().len(), 2);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_mcap_writes_none() {
    let dir = run_dir("none");
    write_records(&dir, 5, (8, 2, 2), 2, false);
    report(&scenario("ball_plate_t1"), &dir, &["--no-mcap"]);
    assert!(!dir.join("run.mcap").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_sensor_run_without_its_obstacle_record_has_no_obstacles_topic() {
    let dir = run_dir("nosensed");
    write_records(&dir, 10, (12, 4, 4), 2, false);
    let s = report(&scenario("uav_cluttered"), &dir, &[]);
    assert!(
        !s["reasons"].to_string().contains("run.mcap"),
        "{}",
        s["reasons"]
    );
    check(&dir, 10, 2, false);
    let _ = std::fs::remove_dir_all(&dir);
}
