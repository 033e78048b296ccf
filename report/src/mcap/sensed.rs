//! The sensed obstacle sets of a run: `obstacles.csv` (lidar-sim), one row per
//! published set: `seq,count,overflow`, then `cx,cy,cz,r` per sphere.

use std::path::Path;

use anyhow::{Context, Result};

/// One published obstacle set.
#[derive(Debug, Clone, PartialEq)]
pub struct SensedSet {
    /// The state seq the set answers.
    pub seq: u64,
    /// Spheres `[cx, cy, cz, r]` (non-finite or non-positive radii dropped).
    pub spheres: Vec<[f64; 4]>,
    /// More obstacles were in range than the set holds.
    pub overflow: bool,
}

/// Reads `obstacles.csv`; a torn last line (after a crash) ends the read, a row whose
/// seq is not a number is skipped.
pub fn read_sensed(path: &Path) -> Result<Vec<SensedSet>> {
    let mut rd = csv::ReaderBuilder::new()
        .flexible(true)
        .from_path(path)
        .with_context(|| format!("open {}", path.display()))?;
    let mut sets = Vec::new();
    for rec in rd.records() {
        let Ok(rec) = rec else { break };
        let Some(seq) = rec.get(0).and_then(|s| s.trim().parse::<u64>().ok()) else {
            continue;
        };
        let num = |i: usize| {
            rec.get(i)
                .and_then(|s| s.trim().parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        let count = rec
            .get(1)
            .and_then(|s| s.trim().parse::<usize>().ok())
            .unwrap_or(0);
        let spheres = (0..count)
            .map(|k| {
                let b = 3 + 4 * k;
                [num(b), num(b + 1), num(b + 2), num(b + 3)]
            })
            .filter(|s| s.iter().all(|v| v.is_finite()) && s[3] > 0.0)
            .collect();
        sets.push(SensedSet {
            seq,
            spheres,
            overflow: num(2) == 1.0,
        });
    }
    Ok(sets)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_of_variable_length_are_read() {
        let dir = std::env::temp_dir().join(format!("tmpc-sensed-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("obstacles.csv");
        std::fs::write(
            &p,
            "seq,count,overflow,cx,cy,cz,r\n0,0,0\n1,2,1,1,2,3,0.5,4,5,6,nan\n2,1,0,1,1",
        )
        .unwrap();
        let s = read_sensed(&p).unwrap();
        assert_eq!(s.len(), 3);
        assert!(s[0].spheres.is_empty());
        assert_eq!(s[1].spheres, vec![[1.0, 2.0, 3.0, 0.5]]);
        assert!(s[1].overflow);
        // A torn sphere (the row ends early) is dropped, the set kept.
        assert!(s[2].spheres.is_empty() && s[2].seq == 2);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
