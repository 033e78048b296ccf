//! Sensor behaviour against independent expectations: the analytic distances of `common::map`.

use common::Map;
use common::map::{Bounds, MapObstacle, Shape};
use common::msg::{MAX_OBSTACLES, ObstacleSet};
use common::scenario::{BeamPattern, SensorMode, SensorNoise};
use lidar_sim::{Beams, FALSE_RETURN_ID, Sensor, SensorSettings, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn map_of(shapes: Vec<Shape>) -> Map {
    Map {
        bounds: Bounds {
            min: [-50.0; 3],
            max: [50.0; 3],
        },
        obstacles: shapes
            .into_iter()
            .enumerate()
            .map(|(i, shape)| MapObstacle {
                name: format!("o{i}"),
                shape,
            })
            .collect(),
    }
}

fn settings(mode: SensorMode, range: f64) -> SensorSettings {
    SensorSettings {
        mode,
        range,
        sphere_radius: 2.0,
        noise: SensorNoise::default(),
        seed: 1,
    }
}

fn sensor(map: &Map, mode: SensorMode, range: f64) -> Sensor {
    Sensor::new(
        World::new(map).expect("valid map"),
        Beams::new(&BeamPattern::default()),
        settings(mode, range),
    )
}

fn cluttered() -> Map {
    Map::load(&crate::support::scenario_path("maps/cluttered.json")).expect("cluttered map")
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn random_shape(rng: &mut ChaCha8Rng) -> Shape {
    let c = [0; 3].map(|_| rng.gen_range(-5.0..5.0));
    match rng.gen_range(0..3) {
        0 => {
            let h = [0; 3].map(|_| rng.gen_range(0.1..2.0));
            Shape::Aabb {
                min: [0, 1, 2].map(|i| c[i] - h[i]),
                max: [0, 1, 2].map(|i| c[i] + h[i]),
            }
        }
        1 => Shape::Obb {
            center: c,
            half_extents: [0; 3].map(|_| rng.gen_range(0.1..2.0)),
            rpy: [0; 3].map(|_| rng.gen_range(-3.2..3.2)),
        },
        _ => Shape::Sphere {
            center: c,
            radius: rng.gen_range(0.1..2.0),
        },
    }
}

/// Exact mode: closest points and distances equal the analytic box/ball formulas of
/// `common::map` on seeded random poses and query points.
#[test]
fn exact_closest_points_match_analytic_distance() {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut compared = 0;
    for _ in 0..200 {
        let shapes: Vec<Shape> = (0..5).map(|_| random_shape(&mut rng)).collect();
        let map = map_of(shapes.clone());
        let mut s = sensor(&map, SensorMode::Exact, 6.0);
        let mut out = ObstacleSet::default();
        for _ in 0..10 {
            let p = [0; 3].map(|_| rng.gen_range(-8.0..8.0));
            s.scan_exact(p, 0, &mut out);
            // Expected: every shape whose analytic distance is ≤ range (with a margin for f32).
            let expected: Vec<usize> = (0..shapes.len())
                .filter(|&i| shapes[i].signed_distance(p).max(0.0) <= 6.0 - 1e-4)
                .collect();
            for &i in &expected {
                let det = s
                    .detections()
                    .iter()
                    .find(|d| d.source == i as u32)
                    .unwrap_or_else(|| panic!("obstacle {i} at {p:?} missing"));
                let q = shapes[i].closest_point(p);
                let d = shapes[i].signed_distance(p).max(0.0);
                assert!(
                    dist(det.point, q) < 1e-4,
                    "point {:?} vs analytic {q:?}",
                    det.point
                );
                assert!((det.distance - d).abs() < 1e-4, "{} vs {d}", det.distance);
                compared += 1;
            }
            for det in s.detections() {
                let d = shapes[det.source as usize].signed_distance(p).max(0.0);
                assert!(d <= 6.0 + 1e-4, "reported an obstacle out of range ({d})");
            }
            // Reported nearest first.
            assert!(
                s.detections()
                    .windows(2)
                    .all(|w| w[0].distance <= w[1].distance)
            );
        }
    }
    assert!(compared > 1000, "only {compared} comparisons");
}

/// Raycast mode: every reported point lies on the surface of its obstacle and within range,
/// and is never nearer than the exact closest point, from random positions on the cluttered map.
#[test]
fn raycast_points_on_surface_and_in_range() {
    let map = cluttered();
    let mut ray = sensor(&map, SensorMode::Raycast, 4.0);
    let mut exact = sensor(&map, SensorMode::Exact, 4.0);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (mut out, mut out2) = (ObstacleSet::default(), ObstacleSet::default());
    let mut points = 0;
    let mut scans = 0;
    while scans < 60 {
        let p = [0, 1, 2].map(|i| rng.gen_range(map.bounds.min[i]..map.bounds.max[i]));
        if map.min_signed_distance(p) < 0.05 {
            continue;
        }
        scans += 1;
        ray.scan_raycast(p, scans, &mut out);
        exact.scan_exact(p, scans, &mut out2);
        out.check().expect("valid set");
        for (o, det) in out.valid().iter().zip(ray.detections()) {
            let shape = &map.obstacles[o.source_id as usize].shape;
            assert!(
                shape.signed_distance(o.center).abs() < 1e-4,
                "not on surface"
            );
            assert!(dist(o.center, p) <= 4.0 + 1e-9);
            assert!((dist(o.center, p) - det.distance).abs() < 1e-9);
            assert_eq!(o.radius, 2.0);
            let ex = exact
                .detections()
                .iter()
                .find(|d| d.source == o.source_id)
                .expect("a raycast-visible obstacle is in range");
            assert!(det.distance >= ex.distance - 1e-4);
            points += 1;
        }
    }
    assert!(points > 20, "only {points} points checked");
}

/// The per-scan candidate list and the per-ray BVH give the same first hits.
#[test]
fn candidate_cast_agrees_with_bvh_cast() {
    let map = cluttered();
    let world = World::new(&map).expect("world");
    let mut s = sensor(&map, SensorMode::Raycast, 4.0);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut out = ObstacleSet::default();
    let mut checked = 0;
    for k in 0..40 {
        let p = [0, 1, 2].map(|i| rng.gen_range(map.bounds.min[i]..map.bounds.max[i]));
        if map.min_signed_distance(p) < 0.05 {
            continue;
        }
        s.scan_raycast(p, k, &mut out);
        // Expected per obstacle: min over beams of the BVH first hit.
        let mut best = vec![f64::INFINITY; map.obstacles.len()];
        for d in s.beams().dirs() {
            if let Some(h) = world.cast_ray(p, *d, 4.0) {
                let b = &mut best[h.obstacle as usize];
                *b = b.min(h.toi);
            }
        }
        let seen: Vec<(u32, f64)> = best
            .iter()
            .enumerate()
            .filter(|(_, b)| b.is_finite())
            .map(|(i, b)| (i as u32, *b))
            .collect();
        assert_eq!(seen.len(), s.detections().len(), "at {p:?}");
        for (i, b) in seen {
            let d = s
                .detections()
                .iter()
                .find(|d| d.source == i)
                .expect("same set");
            assert!((d.distance - b).abs() < 1e-4);
            checked += 1;
        }
    }
    assert!(checked > 5);
}

/// A box behind a wall is missing in raycast mode and present in exact mode.
#[test]
fn occlusion_raycast_vs_exact() {
    let map = map_of(vec![
        Shape::Aabb {
            min: [1.0, -2.0, -2.0],
            max: [1.5, 2.0, 2.0],
        },
        Shape::Aabb {
            min: [3.0, -0.3, -0.3],
            max: [3.5, 0.3, 0.3],
        },
    ]);
    let mut out = ObstacleSet::default();
    let mut s = sensor(&map, SensorMode::Raycast, 4.0);
    s.scan([0.0; 3], 0, &mut out);
    assert_eq!(out.count, 1);
    assert_eq!(out.items[0].source_id, 0);
    assert!(dist(out.items[0].center, [1.0, 0.0, 0.0]) < 1e-5);
    let mut s = sensor(&map, SensorMode::Exact, 4.0);
    s.scan([0.0; 3], 0, &mut out);
    assert_eq!(out.count, 2);
    assert_eq!(out.items[1].source_id, 1);
    assert!(dist(out.items[1].center, [3.0, 0.0, 0.0]) < 1e-5);
}

/// Range edges: a face (and a ball) just inside the range is seen, just outside it is not.
#[test]
fn range_edges() {
    let range = 4.0;
    for mode in [SensorMode::Raycast, SensorMode::Exact] {
        for (gap, seen) in [(-0.01, true), (0.01, false)] {
            let x = range + gap;
            let map = map_of(vec![
                Shape::Aabb {
                    min: [x, -1.0, -1.0],
                    max: [x + 1.0, 1.0, 1.0],
                },
                Shape::Sphere {
                    center: [-x - 0.5, 0.0, 0.0],
                    radius: 0.5,
                },
            ]);
            let mut s = sensor(&map, mode, range);
            let mut out = ObstacleSet::default();
            s.scan([0.0; 3], 0, &mut out);
            if seen {
                assert_eq!(out.count, 2, "{mode:?} gap {gap}");
                for o in out.valid() {
                    assert!((dist(o.center, [0.0; 3]) - x).abs() < 1e-5, "{mode:?}");
                }
            } else {
                assert_eq!(out.count, 0, "{mode:?} gap {gap}");
            }
            assert_eq!(out.overflow, 0);
        }
    }
}

/// An empty map reports nothing (and zeroes the message) in both modes.
#[test]
fn empty_map() {
    let map = map_of(vec![]);
    for mode in [SensorMode::Raycast, SensorMode::Exact] {
        let mut s = sensor(&map, mode, 4.0);
        let mut out = ObstacleSet {
            count: 7,
            ..Default::default()
        };
        out.items[3].radius = 9.0;
        let st = s.scan([1.0, 2.0, 3.0], 11, &mut out);
        assert_eq!((out.seq, out.count, out.overflow), (11, 0, 0));
        assert!(out.items.iter().all(|o| o.radius == 0.0));
        assert_eq!(st.rays_cast, 0);
    }
}

/// 40 balls around the sensor: the nearest 32 are sent, nearest first, 8 counted as overflow.
#[test]
fn overflow_past_capacity() {
    let n = 40;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let shapes: Vec<Shape> = (0..n)
        .map(|k| {
            // Fibonacci sphere directions, distances 1.0 .. 2.95 m (shuffled order by index).
            let z = 1.0 - 2.0 * (k as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let a = golden * k as f64;
            let d = 1.0 + 0.05 * ((k * 17) % n) as f64;
            Shape::Sphere {
                center: [d * r * a.cos(), d * r * a.sin(), d * z],
                radius: 0.2,
            }
        })
        .collect();
    let map = map_of(shapes.clone());
    let mut truth: Vec<(f64, u32)> = shapes
        .iter()
        .enumerate()
        .map(|(i, s)| (s.signed_distance([0.0; 3]), i as u32))
        .collect();
    truth.sort_by(|a, b| a.0.total_cmp(&b.0));
    for mode in [SensorMode::Exact, SensorMode::Raycast] {
        let mut s = sensor(&map, mode, 4.0);
        let mut out = ObstacleSet::default();
        let st = s.scan([0.0; 3], 3, &mut out);
        out.check().expect("valid");
        assert_eq!(st.in_view, n as u32, "{mode:?}");
        assert_eq!(out.count as usize, MAX_OBSTACLES);
        assert_eq!(out.overflow as usize, n - MAX_OBSTACLES);
        let ids: Vec<u32> = out.valid().iter().map(|o| o.source_id).collect();
        let want: Vec<u32> = truth[..MAX_OBSTACLES].iter().map(|t| t.1).collect();
        assert_eq!(ids, want, "{mode:?}: nearest first");
    }
}

/// The default pattern (2° resolution) never misses a 1 m object (box of any orientation,
/// or ball) centred 4 m away in any direction.
#[test]
fn default_pattern_sees_1m_objects_at_4m() {
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let mut out = ObstacleSet::default();
    for k in 0..300 {
        let z: f64 = rng.gen_range(-1.0..1.0);
        let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
        let s = (1.0 - z * z).sqrt();
        let c = [4.0 * s * a.cos(), 4.0 * s * a.sin(), 4.0 * z];
        let shape = if k % 2 == 0 {
            Shape::Obb {
                center: c,
                half_extents: [0.5; 3],
                rpy: [0; 3].map(|_| rng.gen_range(-3.2..3.2)),
            }
        } else {
            Shape::Sphere {
                center: c,
                radius: 0.5,
            }
        };
        let map = map_of(vec![shape]);
        let mut sen = sensor(&map, SensorMode::Raycast, 4.0);
        sen.scan([0.0; 3], 0, &mut out);
        assert_eq!(out.count, 1, "missed {shape:?}");
    }
}

/// Noise is seeded: the same (seed, seq) gives the same set; dropout 1 removes everything;
/// false returns are tagged and within range; range noise keeps points near the surface.
#[test]
fn seeded_noise_and_faults() {
    let map = cluttered();
    let p = [-8.06, -7.0, 3.75]; // 1.06 m from towerA
    let mut s = sensor(&map, SensorMode::Raycast, 4.0);
    let base = s.settings().to_owned();
    let mut a = ObstacleSet::default();
    let mut b = ObstacleSet::default();
    s.set_settings(SensorSettings {
        noise: SensorNoise {
            range_std: 0.02,
            dropout: 0.3,
            false_return_rate: 0.001,
        },
        ..base
    });
    s.scan(p, 5, &mut a);
    s.scan(p, 5, &mut b);
    assert_eq!(a.valid(), b.valid(), "same seq, same set");
    s.scan(p, 6, &mut b);
    assert_ne!(a.valid(), b.valid(), "another seq draws other noise");
    let real: Vec<_> = a
        .valid()
        .iter()
        .filter(|o| o.source_id != FALSE_RETURN_ID)
        .collect();
    assert!(!real.is_empty());
    for o in &real {
        let sd = map.obstacles[o.source_id as usize]
            .shape
            .signed_distance(o.center);
        assert!(
            sd.abs() < 0.15,
            "noisy point {sd} m off the surface (σ = 2 cm)"
        );
    }
    for o in a.valid().iter().filter(|o| o.source_id == FALSE_RETURN_ID) {
        assert!(dist(o.center, p) <= 4.0 + 1e-9);
    }
    // Dropout 1: nothing.
    s.set_settings(SensorSettings {
        noise: SensorNoise {
            dropout: 1.0,
            ..Default::default()
        },
        ..base
    });
    s.scan(p, 5, &mut a);
    assert_eq!(a.count, 0);
    // Every ray a false return on an empty map: capacity filled with tagged echoes.
    let empty = map_of(vec![]);
    let mut s = sensor(&empty, SensorMode::Raycast, 4.0);
    s.set_settings(SensorSettings {
        noise: SensorNoise {
            false_return_rate: 1.0,
            ..Default::default()
        },
        ..base
    });
    let st = s.scan([0.0; 3], 1, &mut a);
    assert_eq!(a.count as usize, MAX_OBSTACLES);
    assert_eq!(st.false_returns as usize, s.beams().len());
    assert!(a.valid().iter().all(|o| o.source_id == FALSE_RETURN_ID));
    // Exact mode with dropout 1: nothing.
    let mut s = sensor(&map, SensorMode::Exact, 4.0);
    s.set_settings(SensorSettings {
        mode: SensorMode::Exact,
        noise: SensorNoise {
            dropout: 1.0,
            ..Default::default()
        },
        ..base
    });
    s.scan(p, 5, &mut a);
    assert_eq!(a.count, 0);
}
