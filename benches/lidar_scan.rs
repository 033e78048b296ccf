//! One default-pattern lidar scan on `scenarios/maps/cluttered.json`, from positions along the
//! start → goal line of `scenarios/uav_cluttered.toml`. Target: median ≤ 0.5 ms per scan.
//!
//! `cargo bench --bench lidar_scan`

// `criterion_group!` generates an undocumented `pub fn`.
#![allow(missing_docs)]

use std::hint::black_box;

use common::Map;
use common::msg::ObstacleSet;
use common::scenario::SensorMode;
use criterion::{Criterion, criterion_group, criterion_main};
use lidar_sim::{Sensor, SensorSettings};

fn setup(mode: SensorMode) -> (Sensor, Map, Vec<(String, [f64; 3])>) {
    let sc = controller::testing::load("uav_cluttered.toml");
    let cfg = sc.sensor.clone().expect("[sensor]");
    let map = Map::load(&sc.map_path().expect("map")).expect("map");
    let mut sensor = Sensor::from_config(&map, &cfg, sc.run.seed).expect("world");
    sensor.set_settings(SensorSettings {
        mode,
        ..*sensor.settings()
    });
    let x0 = &sc.plant.x0;
    let goal = &sc.controller.target;
    let start = [x0[0], x0[1], x0[2]];
    // Points on the straight line start → goal (y = [x y z ψ]; the first three are the
    // position), every 5 %, keeping those outside every obstacle (the line crosses some).
    let points = (1..20)
        .map(|k| k as f64 * 0.05)
        .map(|s| (s, [0, 1, 2].map(|i| start[i] + s * (goal[i] - start[i]))))
        .filter(|(_, p)| map.min_signed_distance(*p) > 0.25)
        .step_by(2)
        .map(|(s, p)| (format!("s={s:.2}"), p))
        .collect();
    (sensor, map, points)
}

fn bench(c: &mut Criterion) {
    for mode in [SensorMode::Raycast, SensorMode::Exact] {
        let (mut sensor, map, points) = setup(mode);
        let mut out = ObstacleSet::default();
        let mut group = c.benchmark_group(format!("lidar_scan_{mode:?}").to_lowercase());
        for (name, p) in &points {
            let st = sensor.scan(*p, 0, &mut out);
            eprintln!(
                "{mode:?} {name} p=({:.2}, {:.2}, {:.2}): pattern {} rays, cast {}, returns {}, in view {}, min dist {:.2}",
                p[0],
                p[1],
                p[2],
                sensor.beams().len(),
                st.rays_cast,
                st.returns,
                st.in_view,
                map.min_signed_distance(*p),
            );
            group.bench_function(name.as_str(), |b| {
                b.iter(|| black_box(sensor.scan(black_box(*p), 0, &mut out)))
            });
        }
        group.finish();
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);
