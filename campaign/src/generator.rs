//! The seeded mission generator: a random box map with a guaranteed free corridor,
//! a start on the floor, a target in the air, optional wind and noise.
//!
//! Every drawn length is rounded to the millimetre before it is used.
//!
//! Mission `i` of a campaign is a pure function of (`GenConfig`, `i`): its random
//! stream is ChaCha8 seeded with the campaign seed on stream `i`, so a case can be
//! regenerated alone, in any order, on any machine.
//!
//! The corridor is a polyline start → above the start at cruise height → one or two
//! random waypoints → the target. A box is kept only if every corridor point, sampled
//! every [`CORRIDOR_STEP`], is at least `corridor_half_width + CORRIDOR_STEP / 2` away
//! from it; since a segment point is within `CORRIDOR_STEP / 2` of a sample, every point of
//! the polyline then has at least `corridor_half_width` of clearance.

use common::map::{Bounds, Map, MapObstacle, Shape};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Spacing of the corridor samples checked against each box, m.
pub const CORRIDOR_STEP: f64 = 0.25;

/// What the generator draws from; every field has a default (see [`GenConfig::default`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GenConfig {
    /// Campaign seed.
    pub seed: u64,
    /// Number of missions.
    pub n: usize,
    /// Map size (x, y, z), m; the map spans [0, size].
    pub size: [f64; 3],
    /// Number of boxes tried per map (boxes crossing the corridor are dropped).
    pub boxes: usize,
    /// Box footprint side range, m.
    pub box_side: [f64; 2],
    /// Half-width of the free corridor, m.
    pub corridor_half_width: f64,
    /// Cruise-height range of the corridor, m.
    pub cruise_z: [f64; 2],
    /// Simulated duration of each mission, s.
    pub duration_s: f64,
    /// Largest horizontal wind force, N (0: no wind).
    pub wind_max: f64,
    /// Measurement noise std-dev on every state (0: none).
    pub measurement_std: f64,
}

impl Default for GenConfig {
    fn default() -> Self {
        GenConfig {
            seed: 1,
            n: 50,
            size: [20.0, 12.0, 8.0],
            boxes: 20,
            box_side: [1.0, 3.0],
            corridor_half_width: 2.0,
            cruise_z: [3.0, 5.0],
            duration_s: 90.0,
            wind_max: 0.0,
            measurement_std: 0.0,
        }
    }
}

impl GenConfig {
    /// Checks every field, naming the field and the value on error.
    pub fn validate(&self) -> Result<(), String> {
        let bad = |f: &str, v: String, why: &str| Err(format!("{f} = {v}: {why}"));
        if self.n == 0 || self.n > 100_000 {
            return bad("n", self.n.to_string(), "must be in 1..=100000");
        }
        if self.size.iter().any(|s| !(s.is_finite() && *s >= 6.0)) {
            return bad(
                "size",
                format!("{:?}", self.size),
                "each side finite, >= 6 m",
            );
        }
        let hw = self.corridor_half_width;
        if !(hw.is_finite() && hw > 0.0 && 2.0 * hw < self.size[1].min(self.size[2])) {
            return bad(
                "corridor_half_width",
                hw.to_string(),
                "must be > 0 and leave the corridor inside the map",
            );
        }
        let [a, b] = self.box_side;
        if !(a.is_finite() && b.is_finite() && a > 0.0 && a <= b) {
            return bad(
                "box_side",
                format!("{:?}", self.box_side),
                "need 0 < min <= max",
            );
        }
        let [z0, z1] = self.cruise_z;
        if !(z0.is_finite() && z1.is_finite() && z0 >= hw && z0 <= z1 && z1 <= self.size[2] - hw) {
            return bad(
                "cruise_z",
                format!("{:?}", self.cruise_z),
                "need half-width <= min <= max <= height - half-width",
            );
        }
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return bad("duration_s", self.duration_s.to_string(), "must be > 0");
        }
        if !(self.wind_max.is_finite() && self.wind_max >= 0.0) {
            return bad("wind_max", self.wind_max.to_string(), "must be >= 0");
        }
        if !(self.measurement_std.is_finite() && self.measurement_std >= 0.0) {
            return bad(
                "measurement_std",
                self.measurement_std.to_string(),
                "must be >= 0",
            );
        }
        if self.boxes > 1000 {
            return bad("boxes", self.boxes.to_string(), "at most 1000");
        }
        Ok(())
    }
}

/// One generated mission.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mission {
    /// Index in the campaign.
    pub index: usize,
    /// Seed of the run's own random streams (`run.seed`).
    pub run_seed: u64,
    /// The map (bounds and boxes).
    pub map: Map,
    /// Start position (on the floor), m.
    pub start: [f64; 3],
    /// Target position, m.
    pub target: [f64; 3],
    /// The free corridor's polyline, start to target, m.
    pub corridor: Vec<[f64; 3]>,
    /// Half-width of the corridor, m.
    pub corridor_half_width: f64,
    /// Constant horizontal wind force (x, y, z), N.
    pub wind: [f64; 3],
    /// Measurement noise std-dev on every state.
    pub measurement_std: f64,
    /// Simulated duration, s.
    pub duration_s: f64,
}

/// A uniform draw from [a, b), rounded to the millimetre: the scenario and map files
/// then carry the exact values (short decimals survive every text round trip).
fn uniform(rng: &mut ChaCha8Rng, [a, b]: [f64; 2]) -> f64 {
    let x = if b > a { rng.gen_range(a..b) } else { a };
    mm(x).clamp(a, b)
}

/// `x` rounded to the millimetre.
fn mm(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

/// Points along the polyline, at most `step` apart, both ends included.
pub fn sample_polyline(points: &[[f64; 3]], step: f64) -> Vec<[f64; 3]> {
    let mut out = Vec::new();
    for w in points.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt();
        let k = (len / step).ceil().max(1.0) as usize;
        for j in 0..k {
            let s = j as f64 / k as f64;
            out.push([0, 1, 2].map(|d| a[d] + s * (b[d] - a[d])));
        }
    }
    if let Some(last) = points.last() {
        out.push(*last);
    }
    out
}

/// Generates mission `index` of the campaign `cfg` (deterministic).
pub fn generate(cfg: &GenConfig, index: usize) -> Mission {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(index as u64);
    let [lx, ly, _] = cfg.size;
    let hw = cfg.corridor_half_width;
    let m = hw.max(1.0);
    let start = [
        uniform(&mut rng, [m, 0.2 * lx]),
        uniform(&mut rng, [m, ly - m]),
        0.0,
    ];
    let cruise = uniform(&mut rng, cfg.cruise_z);
    let target = [
        uniform(&mut rng, [0.8 * lx, lx - m]),
        uniform(&mut rng, [m, ly - m]),
        cruise,
    ];
    let mut corridor = vec![start, [start[0], start[1], cruise]];
    let n_way = rng.gen_range(1..=2usize);
    for k in 0..n_way {
        let f = (k + 1) as f64 / (n_way + 1) as f64;
        let x = mm(start[0] + f * (target[0] - start[0]));
        corridor.push([x, uniform(&mut rng, [m, ly - m]), cruise]);
    }
    corridor.push(target);
    let samples = sample_polyline(&corridor, CORRIDOR_STEP);
    let need = hw + 0.5 * CORRIDOR_STEP;
    let bounds = Bounds {
        min: [0.0; 3],
        max: cfg.size,
    };
    let mut obstacles = Vec::new();
    for k in 0..cfg.boxes {
        let (sx, sy) = (
            uniform(&mut rng, cfg.box_side),
            uniform(&mut rng, cfg.box_side),
        );
        let h = uniform(&mut rng, [0.3 * cfg.size[2], cfg.size[2]]);
        let (x0, y0) = (
            uniform(&mut rng, [0.0, lx - sx]),
            uniform(&mut rng, [0.0, ly - sy]),
        );
        let ob = MapObstacle {
            name: format!("box{k}"),
            shape: Shape::Aabb {
                min: [x0, y0, 0.0],
                max: [mm(x0 + sx), mm(y0 + sy), h],
            },
        };
        if samples.iter().all(|p| ob.shape.signed_distance(*p) >= need) {
            obstacles.push(ob);
        }
    }
    let wind = if cfg.wind_max > 0.0 {
        let (f, a) = (
            uniform(&mut rng, [0.0, cfg.wind_max]),
            uniform(&mut rng, [0.0, std::f64::consts::TAU]),
        );
        [mm(f * a.cos()), mm(f * a.sin()), 0.0]
    } else {
        [0.0; 3]
    };
    Mission {
        index,
        run_seed: rng.r#gen::<u32>() as u64,
        map: Map { bounds, obstacles },
        start,
        target,
        corridor,
        corridor_half_width: hw,
        wind,
        measurement_std: cfg.measurement_std,
        duration_s: cfg.duration_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_missions_other_seed_other_maps() {
        let cfg = GenConfig {
            wind_max: 2.0,
            ..GenConfig::default()
        };
        for i in [0, 7, 49] {
            assert_eq!(generate(&cfg, i), generate(&cfg, i));
        }
        let other = GenConfig {
            seed: 2,
            ..cfg.clone()
        };
        assert_ne!(generate(&cfg, 3), generate(&other, 3));
        assert_ne!(generate(&cfg, 3), generate(&cfg, 4));
    }

    #[test]
    fn corridor_stays_clear_of_every_box_and_inside_the_map() {
        let cfg = GenConfig {
            boxes: 40,
            ..GenConfig::default()
        };
        let mut kept = 0;
        for i in 0..50 {
            let m = generate(&cfg, i);
            kept += m.map.obstacles.len();
            // Much finer than the generator's own sampling: the guarantee holds between samples.
            for p in sample_polyline(&m.corridor, 0.01) {
                for d in 0..3 {
                    assert!(
                        p[d] >= 0.0 && p[d] <= cfg.size[d],
                        "mission {i}: {p:?} outside"
                    );
                }
                for ob in &m.map.obstacles {
                    let c = ob.shape.signed_distance(p);
                    assert!(
                        c >= cfg.corridor_half_width,
                        "mission {i}: {} at {c} m of {p:?}",
                        ob.name
                    );
                }
            }
        }
        assert!(
            kept > 50,
            "maps should not be empty: {kept} boxes in 50 maps"
        );
    }

    #[test]
    fn bad_config_names_the_field() {
        let cfg = GenConfig {
            corridor_half_width: -1.0,
            ..GenConfig::default()
        };
        assert!(
            cfg.validate()
                .unwrap_err()
                .contains("corridor_half_width = -1")
        );
        assert!(GenConfig::default().validate().is_ok());
    }
}
