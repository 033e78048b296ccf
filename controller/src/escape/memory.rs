//! The memory of what was seen: sensed obstacles as balls (centre, bounding radius),
//! kept after they leave the sensor's range so a detour can be planned around them.
//!
//! Bounded by count and by age, its storage allocated once at start-up:
//! * a sensed obstacle whose centre lies within `memory_merge_m` of a remembered one
//!   refreshes that entry (last seen now, radius the larger of the two) instead of
//!   taking a new one, so a surface scanned many times costs a few entries;
//! * an entry not seen for `memory_max_age_s` is forgotten;
//! * a new entry in a full memory replaces the entry seen longest ago.

use common::msg::Obstacle;

use super::stall::{bounding_radius, dist};

/// One remembered obstacle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Remembered {
    /// Centre in the avoidance outputs' coordinates (unused components 0).
    pub center: [f64; 3],
    /// Radius that contains it, m.
    pub radius: f64,
    /// Simulation time it was last sensed, s.
    pub last_seen: f64,
}

/// Fixed-capacity memory of sensed obstacles.
#[derive(Debug, Clone)]
pub struct Memory {
    entries: Vec<Remembered>,
    capacity: usize,
    merge: f64,
    max_age: f64,
    d: usize,
    /// Entries replaced because the memory was full.
    pub evicted: u64,
    /// Entries forgotten for their age.
    pub expired: u64,
}

impl Memory {
    /// An empty memory of `capacity` entries over `d` ≤ 3 coordinates.
    pub fn new(capacity: usize, merge: f64, max_age: f64, d: usize) -> Memory {
        Memory {
            entries: Vec::with_capacity(capacity),
            capacity,
            merge,
            max_age,
            d: d.min(3),
            evicted: 0,
            expired: 0,
        }
    }

    /// The remembered obstacles.
    pub fn entries(&self) -> &[Remembered] {
        &self.entries
    }

    /// Capacity (fixed).
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Forgets everything (a new run).
    pub fn clear(&mut self) {
        self.entries.clear();
    }

    /// Forgets the entries not seen for longer than the age bound at time `t`.
    pub fn expire(&mut self, t: f64) {
        let (max_age, before) = (self.max_age, self.entries.len());
        self.entries.retain(|e| t - e.last_seen <= max_age);
        self.expired += (before - self.entries.len()) as u64;
    }

    /// Takes the obstacles sensed at time `t` (invalid primitives are skipped).
    pub fn observe(&mut self, t: f64, sensed: &[Obstacle]) {
        for ob in sensed {
            if let Some(r) = bounding_radius(ob)
                && ob.center.iter().all(|v| v.is_finite())
            {
                self.insert(t, ob.center, r);
            }
        }
    }

    /// Takes one ball: merges it into an entry within the merge distance, else
    /// stores it (replacing the entry seen longest ago when full).
    pub fn insert(&mut self, t: f64, center: [f64; 3], radius: f64) {
        let d = self.d;
        let mut c = [0.0; 3];
        c[..d].copy_from_slice(&center[..d]);
        for e in self.entries.iter_mut() {
            if dist(&e.center[..d], &c[..d]) <= self.merge {
                e.last_seen = t;
                e.radius = e.radius.max(radius);
                return;
            }
        }
        let fresh = Remembered {
            center: c,
            radius,
            last_seen: t,
        };
        if self.entries.len() < self.capacity {
            self.entries.push(fresh);
            return;
        }
        let mut oldest = 0;
        for (i, e) in self.entries.iter().enumerate() {
            if e.last_seen < self.entries[oldest].last_seen {
                oldest = i;
            }
        }
        self.entries[oldest] = fresh;
        self.evicted += 1;
    }

    /// Whether the segment from `a` to `b` keeps `clearance` from every entry's
    /// surface.
    pub fn segment_clear(&self, a: &[f64], b: &[f64], clearance: f64) -> bool {
        let d = self.d;
        self.entries
            .iter()
            .all(|e| segment_point_dist(&a[..d], &b[..d], &e.center[..d]) >= e.radius + clearance)
    }
}

/// Distance from point `p` to the segment [a, b].
pub fn segment_point_dist(a: &[f64], b: &[f64], p: &[f64]) -> f64 {
    let (mut ab2, mut ap_ab) = (0.0, 0.0);
    for i in 0..a.len() {
        ab2 += (b[i] - a[i]) * (b[i] - a[i]);
        ap_ab += (p[i] - a[i]) * (b[i] - a[i]);
    }
    let s = if ab2 > 0.0 {
        (ap_ab / ab2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (0..a.len())
        .map(|i| {
            let q = a[i] + s * (b[i] - a[i]) - p[i];
            q * q
        })
        .sum::<f64>()
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ten thousand distinct points into a memory of 64: never more than 64 entries,
    /// no reallocation, the newest kept, and the oldest evicted.
    #[test]
    fn memory_stays_within_its_bound() {
        let mut m = Memory::new(64, 0.5, 1e9, 3);
        let ptr = m.entries.as_ptr();
        for k in 0..10_000 {
            let t = k as f64 * 0.01;
            m.insert(t, [k as f64, 0.0, 0.0], 2.0);
            assert!(m.entries().len() <= 64);
        }
        assert_eq!(m.entries().len(), 64);
        assert_eq!(m.entries.as_ptr(), ptr, "storage allocated once");
        assert_eq!(m.evicted, 10_000 - 64);
        let oldest = m
            .entries()
            .iter()
            .map(|e| e.center[0])
            .fold(f64::MAX, f64::min);
        assert_eq!(
            oldest,
            (10_000 - 64) as f64,
            "the entries seen longest ago went first"
        );
    }

    /// A surface point seen again refreshes its entry; entries expire with age.
    #[test]
    fn merging_and_age_bound() {
        let mut m = Memory::new(16, 0.5, 10.0, 3);
        m.observe(0.0, &[Obstacle::sphere([1.0, 2.0, 3.0], 2.0)]);
        m.observe(1.0, &[Obstacle::sphere([1.2, 2.0, 3.0], 2.5)]);
        assert_eq!(m.entries().len(), 1);
        assert_eq!(m.entries()[0].last_seen, 1.0);
        assert_eq!(m.entries()[0].radius, 2.5);
        m.observe(5.0, &[Obstacle::sphere([9.0, 2.0, 3.0], 2.0)]);
        m.expire(11.5);
        assert_eq!(
            m.entries().len(),
            1,
            "the entry last seen at 1 s is forgotten"
        );
        assert_eq!(m.expired, 1);
        // NaN centres and invalid radii are not remembered.
        m.observe(6.0, &[Obstacle::sphere([f64::NAN, 0.0, 0.0], 1.0)]);
        m.observe(6.0, &[Obstacle::sphere([0.0, 0.0, 0.0], -1.0)]);
        assert_eq!(m.entries().len(), 1);
    }

    #[test]
    fn segments_against_balls() {
        let mut m = Memory::new(4, 0.5, 1e9, 3);
        m.insert(0.0, [0.0, 0.0, 10.0], 2.0);
        assert!(!m.segment_clear(&[-5.0, 0.0, 10.0], &[5.0, 0.0, 10.0], 1.0));
        assert!(m.segment_clear(&[-5.0, 3.5, 10.0], &[5.0, 3.5, 10.0], 1.0));
        assert!(!m.segment_clear(&[-5.0, 3.5, 10.0], &[5.0, 3.5, 10.0], 2.0));
    }
}
