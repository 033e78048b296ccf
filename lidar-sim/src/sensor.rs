//! The sensor model: one scan of the [`World`] from a position, into an [`ObstacleSet`].
//!
//! # What is reported
//! Every obstacle "in view" becomes one sphere of radius `sphere_radius` centred at the
//! closest *measured* point of its boundary (`source_id` = the map obstacle index). The
//! spheres are sorted nearest first; at most [`MAX_OBSTACLES`] are sent, the rest are counted
//! in `overflow`.
//!
//! * **`raycast`** ([`Sensor::scan_raycast`]): each beam of the [`Beams`] pattern is cast from
//!   the position to `range` through the BVH; its first hit (occlusion!) is a return at
//!   distance t on obstacle i. Per obstacle the return with the smallest t is kept; the point
//!   is `p + t·dir`. An obstacle hidden behind others is not seen.
//! * **`exact`** ([`Sensor::scan_exact`]): the paper's idealisation — for every obstacle whose
//!   distance is ≤ `range`, its exact closest point (parry point projection, BVH broad phase).
//!
//! # Noise and faults (seeded)
//! All random numbers of the scan of state `seq` come from `ChaCha8(seed ⊕ salt)` on stream
//! `seq`, positioned per ray (per obstacle in exact mode). A scan is therefore a pure function
//! of `(world, position, seq, seed)`: answering a duplicate state gives the same set.
//!
//! Raycast, per ray:
//! 1. with probability `dropout` the ray returns nothing;
//! 2. a true return gets range noise t ← t + N(0, range_std²), clamped at 0; a return pushed
//!    past `range` is lost;
//! 3. with probability `false_return_rate` it returns a spurious echo at t_f ~ U(0, range]
//!    (dust, multipath); it replaces the true return if nearer. A spurious echo is reported as
//!    its own sphere with `source_id = u32::MAX`.
//!
//! Exact, per obstacle in range: dropout (the obstacle is missed this scan) and range noise
//! along the line of sight; per scan, with probability `false_return_rate`, one spurious
//! sphere at a uniformly random direction and range.
//!
//! # Cost
//! Scratch buffers are sized at construction; a scan performs no heap allocation (parry's BVH
//! traversal uses a 32-entry inline stack). If no obstacle lies within `range` and there are
//! no false returns, the raycast scan casts no ray at all (the result is the same: no ray can
//! hit anything within range).

use common::Map;
use common::map::MapError;
use common::msg::{MAX_OBSTACLES, Obstacle, ObstacleSet, State};
use common::scenario::{BeamPattern, SensorConfig, SensorMode, SensorNoise};
use parry3d::query::Ray;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::beams::Beams;
use crate::world::{Prepared, World, v3};

/// `source_id` of a spurious (false) return.
pub const FALSE_RETURN_ID: u32 = u32::MAX;

/// Mixed into `run.seed` so the sensor's random stream differs from the plant's.
const SEED_SALT: u64 = 0x4c49_4441_525f_5345; // "LIDAR_SE"

/// Above this many obstacles within range, rays go through the BVH instead of the candidate list.
const PREPARED_MAX: usize = 12;

/// RNG words reserved per ray / per obstacle (a draw never needs more than a few).
const WORDS_PER_ITEM: u128 = 64;

/// Everything a [`Sensor`] needs besides the world and the beams.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSettings {
    /// `raycast` or `exact`.
    pub mode: SensorMode,
    /// Range, m (> 0).
    pub range: f64,
    /// Radius of each reported sphere, m (> 0).
    pub sphere_radius: f64,
    /// Noise and faults.
    pub noise: SensorNoise,
    /// Seed of the random stream (the scenario's `run.seed`).
    pub seed: u64,
}

impl SensorSettings {
    /// Settings from a scenario's `[sensor]` section and `run.seed`.
    pub fn from_config(cfg: &SensorConfig, seed: u64) -> Self {
        SensorSettings {
            mode: cfg.mode,
            range: cfg.range,
            sphere_radius: cfg.sphere_radius,
            noise: cfg.noise,
            seed,
        }
    }

    fn noisy(&self) -> bool {
        self.noise.range_std > 0.0 || self.noise.dropout > 0.0 || self.noise.false_return_rate > 0.0
    }
}

/// One obstacle in view, before truncation to the message capacity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Distance from the sensor to `point`, m.
    pub distance: f64,
    /// Closest measured point of the obstacle, m.
    pub point: [f64; 3],
    /// Map obstacle index, or [`FALSE_RETURN_ID`].
    pub source: u32,
}

/// Counters of one scan.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ScanStats {
    /// Rays cast through the BVH (0 in exact mode or when nothing is in range).
    pub rays_cast: u32,
    /// Rays that returned an echo (true or false) within range.
    pub returns: u32,
    /// Rays (raycast) or obstacles (exact) lost to dropout.
    pub dropped: u32,
    /// Spurious returns reported.
    pub false_returns: u32,
    /// Obstacles (and spurious echoes) in view, before truncation.
    pub in_view: u32,
    /// In view but not sent (`in_view − count`).
    pub overflow: u32,
}

/// Why a position could not be read from a state.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PositionError {
    /// A position index is not below the state's dimension.
    #[error("position index {index} is not below the state dimension {dim}")]
    Dimension {
        /// Offending index.
        index: usize,
        /// State dimension.
        dim: usize,
    },
    /// A position component is NaN or infinite.
    #[error("state x[{index}] = {value} is not finite")]
    NonFinite {
        /// State index.
        index: usize,
        /// Value.
        value: f64,
    },
}

/// Reads the sensor position `[x[i0], x[i1], x[i2]]` from a state, checking dimension and finiteness.
pub fn position_from_state(state: &State, indices: [usize; 3]) -> Result<[f64; 3], PositionError> {
    let x = state.values();
    let mut p = [0.0; 3];
    for (k, &i) in indices.iter().enumerate() {
        let v = *x.get(i).ok_or(PositionError::Dimension {
            index: i,
            dim: x.len(),
        })?;
        if !v.is_finite() {
            return Err(PositionError::NonFinite { index: i, value: v });
        }
        p[k] = v;
    }
    Ok(p)
}

/// A lidar-like sensor on a static world. Build once, then [`Sensor::scan`] per state.
#[derive(Debug, Clone)]
pub struct Sensor {
    world: World,
    beams: Beams,
    settings: SensorSettings,
    /// Per obstacle: best (smallest) measured distance this scan, `INFINITY` if none.
    best: Vec<f64>,
    /// Per obstacle: the point at `best`.
    best_point: Vec<[f64; 3]>,
    /// Obstacles with a finite `best` this scan (to reset only those).
    touched: Vec<u32>,
    /// Everything in view this scan, sorted nearest first after the scan.
    detections: Vec<Detection>,
    /// Obstacles within range, prepared for the ray loop.
    prepared: Vec<Prepared>,
}

impl Sensor {
    /// A sensor on `world` with the given beams and settings.
    pub fn new(world: World, beams: Beams, settings: SensorSettings) -> Sensor {
        let n = world.len();
        // Spurious echoes are bounded by the ray count; reserve for the common case and let
        // the vector grow (once) only in extreme noise settings.
        let reserve = n + MAX_OBSTACLES * 4;
        Sensor {
            world,
            beams,
            settings,
            best: vec![f64::INFINITY; n],
            best_point: vec![[0.0; 3]; n],
            touched: Vec::with_capacity(n),
            detections: Vec::with_capacity(reserve),
            prepared: Vec::with_capacity(n),
        }
    }

    /// Builds world, beams and settings from a map and a scenario's `[sensor]` section.
    pub fn from_config(map: &Map, cfg: &SensorConfig, seed: u64) -> Result<Sensor, MapError> {
        Ok(Sensor::new(
            World::new(map)?,
            Beams::new(&cfg.beams),
            SensorSettings::from_config(cfg, seed),
        ))
    }

    /// A raycast sensor with the default pattern and no noise (for tests and benches).
    pub fn with_defaults(world: World, range: f64, sphere_radius: f64) -> Sensor {
        Sensor::new(
            world,
            Beams::new(&BeamPattern::default()),
            SensorSettings {
                mode: SensorMode::Raycast,
                range,
                sphere_radius,
                noise: SensorNoise::default(),
                seed: 0,
            },
        )
    }

    /// The world.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The beams.
    pub fn beams(&self) -> &Beams {
        &self.beams
    }

    /// The settings.
    pub fn settings(&self) -> &SensorSettings {
        &self.settings
    }

    /// Changes the settings (mode, range, noise …) without rebuilding the world.
    pub fn set_settings(&mut self, settings: SensorSettings) {
        self.settings = settings;
    }

    /// Everything in view in the last scan, nearest first (not truncated to the capacity).
    pub fn detections(&self) -> &[Detection] {
        &self.detections
    }

    /// Scans with the configured mode from `p` for state `seq`, writing `out`
    /// (`seq`, `count`, `overflow`, `items`; `stamp_ns` is left to the sender).
    pub fn scan(&mut self, p: [f64; 3], seq: u64, out: &mut ObstacleSet) -> ScanStats {
        match self.settings.mode {
            SensorMode::Raycast => self.scan_raycast(p, seq, out),
            SensorMode::Exact => self.scan_exact(p, seq, out),
        }
    }

    fn rng(&self, seq: u64) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::seed_from_u64(self.settings.seed ^ SEED_SALT);
        rng.set_stream(seq);
        rng
    }

    /// Raycast scan (occlusion applies); see the module docs.
    pub fn scan_raycast(&mut self, p: [f64; 3], seq: u64, out: &mut ObstacleSet) -> ScanStats {
        let mut st = ScanStats::default();
        self.detections.clear();
        let range = self.settings.range;
        let noise = self.settings.noise;
        let noisy = self.settings.noisy();

        // Broad phase (BVH): the obstacles within range, in a sensor-centred frame. Only they
        // can return an echo within range, so casting against them alone is exact, occlusion
        // included. With many candidates the per-ray BVH is used instead.
        let any = self.world.prepare(p, range, &mut self.prepared);
        let use_bvh = self.prepared.len() > PREPARED_MAX;
        if any || noise.false_return_rate > 0.0 {
            let origin = v3(p);
            let mut rng = self.rng(seq);
            let max_toi = range as f32;
            let (d32, inv32) = self.beams.dirs32();
            for (k, d) in self.beams.dirs().iter().enumerate() {
                let hit = if !any {
                    None
                } else if use_bvh {
                    st.rays_cast += 1;
                    self.world.cast_ray_f32(&Ray::new(origin, d32[k]), max_toi)
                } else {
                    st.rays_cast += 1;
                    World::cast_prepared(&self.prepared, d32[k], inv32[k], max_toi)
                };
                let mut ret = hit.map(|(i, t)| (i, t as f64));
                if noisy {
                    rng.set_word_pos(k as u128 * WORDS_PER_ITEM);
                    if noise.dropout > 0.0 && rng.r#gen::<f64>() < noise.dropout {
                        if ret.is_some() {
                            st.dropped += 1;
                        }
                        continue;
                    }
                    if let Some((_, t)) = ret.as_mut()
                        && noise.range_std > 0.0
                    {
                        let n: f64 = StandardNormal.sample(&mut rng);
                        *t = (*t + noise.range_std * n).max(0.0);
                        if *t > range {
                            ret = None;
                        }
                    }
                    if noise.false_return_rate > 0.0 && rng.r#gen::<f64>() < noise.false_return_rate
                    {
                        // U(0, range]
                        let tf = range * (1.0 - rng.r#gen::<f64>());
                        if ret.is_none_or(|(_, t)| tf < t) {
                            ret = Some((FALSE_RETURN_ID, tf));
                        }
                    }
                }
                let Some((i, t)) = ret else { continue };
                st.returns += 1;
                let point = [p[0] + t * d[0], p[1] + t * d[1], p[2] + t * d[2]];
                if i == FALSE_RETURN_ID {
                    st.false_returns += 1;
                    self.detections.push(Detection {
                        distance: t,
                        point,
                        source: FALSE_RETURN_ID,
                    });
                    continue;
                }
                let Some(b) = self.best.get_mut(i as usize) else {
                    continue;
                };
                if b.is_infinite() {
                    self.touched.push(i);
                }
                if t < *b {
                    *b = t;
                    self.best_point[i as usize] = point;
                }
            }
        }
        for &i in &self.touched {
            let iu = i as usize;
            self.detections.push(Detection {
                distance: self.best[iu],
                point: self.best_point[iu],
                source: i,
            });
            self.best[iu] = f64::INFINITY;
        }
        self.touched.clear();
        self.finish(seq, out, &mut st);
        st
    }

    /// Exact scan (no occlusion); see the module docs.
    pub fn scan_exact(&mut self, p: [f64; 3], seq: u64, out: &mut ObstacleSet) -> ScanStats {
        let mut st = ScanStats::default();
        self.detections.clear();
        let range = self.settings.range;
        let noise = self.settings.noise;
        let noisy = self.settings.noisy();
        let mut rng = self.rng(seq);
        let dets = &mut self.detections;
        self.world.for_each_within(p, range, |cp| {
            let mut det = Detection {
                distance: cp.distance,
                point: cp.point,
                source: cp.obstacle,
            };
            if noisy {
                rng.set_word_pos(cp.obstacle as u128 * WORDS_PER_ITEM);
                if noise.dropout > 0.0 && rng.r#gen::<f64>() < noise.dropout {
                    st.dropped += 1;
                    return;
                }
                if noise.range_std > 0.0 && cp.distance > 0.0 {
                    let n: f64 = StandardNormal.sample(&mut rng);
                    let t = (cp.distance + noise.range_std * n).max(0.0);
                    if t > range {
                        return;
                    }
                    let s = t / cp.distance;
                    det.point = [0, 1, 2].map(|k| p[k] + s * (cp.point[k] - p[k]));
                    det.distance = t;
                }
            }
            dets.push(det);
        });
        if noise.false_return_rate > 0.0 {
            // Past every obstacle's words.
            rng.set_word_pos((self.world.len() as u128 + 1) * WORDS_PER_ITEM);
            if rng.r#gen::<f64>() < noise.false_return_rate {
                let z: f64 = rng.gen_range(-1.0..=1.0);
                let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
                let t = range * (1.0 - rng.r#gen::<f64>());
                let s = (1.0 - z * z).max(0.0).sqrt();
                let d = [s * a.cos(), s * a.sin(), z];
                st.false_returns += 1;
                self.detections.push(Detection {
                    distance: t,
                    point: [0, 1, 2].map(|k| p[k] + t * d[k]),
                    source: FALSE_RETURN_ID,
                });
            }
        }
        self.finish(seq, out, &mut st);
        st
    }

    /// Sorts the detections nearest first, fills `out` with the nearest `MAX_OBSTACLES`.
    fn finish(&mut self, seq: u64, out: &mut ObstacleSet, st: &mut ScanStats) {
        // Total order (distance, source): deterministic for equal distances. In-place, no allocation.
        self.detections.sort_unstable_by(|a, b| {
            a.distance
                .total_cmp(&b.distance)
                .then(a.source.cmp(&b.source))
        });
        let n = self.detections.len();
        let count = n.min(MAX_OBSTACLES);
        out.seq = seq;
        out.count = count as u32;
        out.overflow = (n - count) as u32;
        for (slot, d) in out.items.iter_mut().zip(self.detections.iter()) {
            let mut o = Obstacle::sphere(d.point, self.settings.sphere_radius);
            o.source_id = d.source;
            *slot = o;
        }
        for slot in out.items.iter_mut().skip(count) {
            *slot = Obstacle::default();
        }
        st.in_view = n as u32;
        st.overflow = out.overflow;
    }
}
