//! The vehicle's track: each trajectory row's output y and its position in the map
//! frame, giving `/tf` (the vehicle's pose per sample), the path, and the y_a/target
//! markers of `/scene/setpoints`.

use common::scenario::Scenario;
use models::Model;
use serde_json::Value;

use super::foxglove::{frame_transform, scene_update};
use super::plain::step_time;
use super::scene::{self, Placement};
use super::table::Table;
use crate::records::{TrajRow, input_or_last};
use crate::safety::Safety;

/// Outputs and positions of a run's trajectory rows.
pub struct Track {
    placement: Placement,
    /// Output y of every trajectory row (empty where the row's dimensions are not the
    /// model's).
    ys: Vec<Vec<f64>>,
    /// Position of every sample row.
    samples: Vec<[f64; 3]>,
    /// Marker size for the scene ([`scene::marker_size`]).
    size: f64,
}

impl Track {
    /// The track of `traj` under the scenario's model and geometry.
    pub fn new(s: &Scenario, safety: &Safety, model: &dyn Model, traj: &[TrajRow]) -> Track {
        let placement = Placement::new(s, safety);
        let mut last_u = Vec::new();
        let ys: Vec<Vec<f64>> = traj
            .iter()
            .map(|r| {
                if r.x.len() != model.nx() || r.u.len() != model.nu() {
                    return Vec::new();
                }
                let mut y = vec![0.0; model.ny()];
                model.output(&r.x, &input_or_last(&r.u, &mut last_u), &mut y);
                y
            })
            .collect();
        let samples: Vec<[f64; 3]> = traj
            .iter()
            .zip(&ys)
            .filter(|(r, _)| r.sample)
            .map(|(r, y)| placement.position(&r.x, y))
            .collect();
        let size = scene::marker_size(&samples);
        Track {
            placement,
            ys,
            samples,
            size,
        }
    }

    /// The placement rule.
    pub fn placement(&self) -> &Placement {
        &self.placement
    }

    /// The outputs, one per trajectory row.
    pub fn outputs(&self) -> &[Vec<f64>] {
        &self.ys
    }

    /// The positions of the sample rows.
    pub fn samples(&self) -> &[[f64; 3]] {
        &self.samples
    }

    /// The marker size.
    pub fn size(&self) -> f64 {
        self.size
    }

    /// `/tf`: the vehicle's pose at every sample row.
    pub fn transforms<'a>(
        &'a self,
        traj: &'a [TrajRow],
    ) -> impl Iterator<Item = (u64, Value)> + 'a {
        traj.iter()
            .zip(&self.ys)
            .filter(|(r, _)| r.sample)
            .map(|(r, y)| {
                let t = super::log_time(r.t);
                let p = self.placement.position(&r.x, y);
                (t, frame_transform(t, p, self.placement.attitude(&r.x)))
            })
    }

    /// `/scene/setpoints`: y_a and the target of every controller row.
    pub fn setpoints<'a>(
        &'a self,
        t: &'a Table,
        ts: f64,
    ) -> impl Iterator<Item = (u64, Value)> + 'a {
        let array = |o: &Value, k: &str| -> Vec<f64> {
            o[k].as_array()
                .map(|a| a.iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect())
                .unwrap_or_default()
        };
        (0..t.len()).map(move |i| {
            let ns = step_time(t, i, ts);
            let o = t.object(i);
            let y_a = self.placement.of_outputs(&array(&o, "y_a"));
            let target = self.placement.of_outputs(&array(&o, "target"));
            (
                ns,
                scene_update(scene::setpoints(ns, y_a, target, self.size)),
            )
        })
    }
}
