//! `run.mcap`: a finished run's records as one MCAP file that Foxglove opens (3D scene
//! and plots), written by `tmpc-report` beside `summary.json`.
//!
//! Every message is JSON; its log and publish time are the simulation time of the
//! record (t = 0 is 1970-01-01 00:00:00 in a viewer). Topics and their messages:
//!
//! | topic | schema | one message per |
//! |---|---|---|
//! | `/state` | `tmpc.State` | `trajectory.csv` row (samples and substeps): `t, seq, kind, x, y, flags` |
//! | `/input` | `tmpc.Input` | sample row with an applied input: `t, seq, u, input_seq, flags, latency_us` |
//! | `/telemetry` | `tmpc.Telemetry` | `controller.csv` row, every column (families such as `y_a0..` as arrays) |
//! | `/tf` | `foxglove.FrameTransform` | sample row: the pose of frame `vehicle` in frame `map` |
//! | `/scene/map` | `foxglove.SceneUpdate` | run (t = 0): the map's boxes, spheres and bounds, the plate's ellipses or the keep-out regions |
//! | `/scene/vehicle` | `foxglove.SceneUpdate` | run (t = 0): the vehicle's body, locked to frame `vehicle` |
//! | `/scene/path` | `foxglove.SceneUpdate` | run (t = 0): the true path through every sample |
//! | `/scene/setpoints` | `foxglove.SceneUpdate` | `controller.csv` row: y_a (green) and the target (red) |
//! | `/scene/obstacles` | `foxglove.SceneUpdate` | `obstacles.csv` row (runs with a sensor): the sensed spheres |
//!
//! Messages are written in log-time order (the sources merged; ties in the order of the
//! table), zstd-compressed in chunks, with the summary section and its statistics.

pub mod foxglove;
pub mod plain;
pub mod readback;
pub mod scene;
pub mod sensed;
pub mod table;
pub mod track;

use std::collections::BTreeMap;
use std::io::Cursor;
use std::iter::Peekable;
use std::path::Path;

use anyhow::{Context, Result};
use common::record::write_atomic;
use common::scenario::Scenario;
use serde_json::Value;

use self::foxglove::scene_update;
use self::track::Track;
use crate::safety::Safety;
use crate::summary::Records;

/// The file name in the run's output dir.
pub const FILE: &str = "run.mcap";

/// What was written.
#[derive(Debug, Clone)]
pub struct Written {
    /// File size, bytes.
    pub bytes: u64,
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
}

/// One message source: a channel and its messages in log-time order.
struct Source<'a> {
    topic: &'static str,
    channel: u16,
    seq: u32,
    next: Peekable<Box<dyn Iterator<Item = (u64, Value)> + 'a>>,
}

/// Seconds of simulation time as a log time in ns (0 for negative or non-finite).
pub fn log_time(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e9).round() as u64
    } else {
        0
    }
}

/// The writer's channels, schemas registered once per name.
struct Channels<'w> {
    w: &'w mut ::mcap::Writer<Cursor<Vec<u8>>>,
    schemas: BTreeMap<String, u16>,
}

impl Channels<'_> {
    fn add(&mut self, topic: &str, schema: &Value) -> Result<u16> {
        let name = schema["title"].as_str().unwrap_or("").to_string();
        let id = match self.schemas.get(&name) {
            Some(id) => *id,
            None => {
                let data = serde_json::to_vec(schema)?;
                let id = self.w.add_schema(&name, "jsonschema", &data)?;
                self.schemas.insert(name, id);
                id
            }
        };
        Ok(self.w.add_channel(id, topic, "json", &BTreeMap::new())?)
    }
}

/// A source of `items` on a new channel `topic`.
fn source<'a>(
    ch: &mut Channels<'_>,
    topic: &'static str,
    schema: &Value,
    items: impl Iterator<Item = (u64, Value)> + 'a,
) -> Result<Source<'a>> {
    let boxed: Box<dyn Iterator<Item = (u64, Value)> + 'a> = Box::new(items);
    Ok(Source {
        topic,
        channel: ch.add(topic, schema)?,
        seq: 0,
        next: boxed.peekable(),
    })
}

/// Writes the messages of `sources` merged by log time; returns the count per topic.
fn drain(
    w: &mut ::mcap::Writer<Cursor<Vec<u8>>>,
    mut sources: Vec<Source<'_>>,
) -> Result<BTreeMap<String, u64>> {
    let mut counts: BTreeMap<String, u64> =
        sources.iter().map(|s| (s.topic.to_string(), 0)).collect();
    loop {
        let mut best: Option<(usize, u64)> = None;
        for (i, s) in sources.iter_mut().enumerate() {
            if let Some((t, _)) = s.next.peek()
                && best.is_none_or(|(_, b)| *t < b)
            {
                best = Some((i, *t));
            }
        }
        let Some((i, _)) = best else { break };
        let s = &mut sources[i];
        let Some((t, msg)) = s.next.next() else { break };
        let data = serde_json::to_vec(&msg)?;
        w.write_to_known_channel(
            &::mcap::records::MessageHeader {
                channel_id: s.channel,
                sequence: s.seq,
                log_time: t,
                publish_time: t,
            },
            &data,
        )?;
        s.seq = s.seq.wrapping_add(1);
        *counts.entry(s.topic.to_string()).or_default() += 1;
    }
    Ok(counts)
}

/// The run's metadata record: scenario name, model, mode, Ts, duration.
fn metadata(s: &Scenario) -> ::mcap::records::Metadata {
    let mut m = BTreeMap::new();
    m.insert("scenario".into(), s.name());
    m.insert("model".into(), format!("{:?}", s.plant.model));
    m.insert("mode".into(), format!("{:?}", s.run.mode));
    m.insert("ts_s".into(), s.controller.ts.to_string());
    m.insert("duration_s".into(), s.run.duration_s.to_string());
    ::mcap::records::Metadata {
        name: "tmpc.run".into(),
        metadata: m,
    }
}

/// Writes `out/run.mcap` from the run's records (atomically: a complete file or none).
/// `obstacles.csv` is read when the scenario has a sensor and the file exists.
pub fn write_run_mcap(s: &Scenario, out: &Path, rec: &Records) -> Result<Written> {
    let safety = Safety::from_scenario(s)?;
    let model = models::build_model(&s.plant, false)?;
    let pos = Track::new(s, &safety, model.as_ref(), &rec.traj);
    let telemetry = match table::Table::read(&out.join("controller.csv")) {
        Ok(t) => Some(t),
        Err(_) if rec.ctrl.is_empty() => None,
        Err(e) => return Err(e),
    };
    // A run with a sensor whose lidar-sim never wrote its record has no obstacles topic.
    let obstacles = out.join("obstacles.csv");
    let sets = if s.sensor.is_some() && obstacles.is_file() {
        Some(sensed::read_sensed(&obstacles)?)
    } else {
        None
    };
    let opts = ::mcap::WriteOptions::new()
        .compression(Some(::mcap::Compression::Zstd))
        .compression_threads(0);
    let mut w = opts.create(Cursor::new(Vec::new()))?;
    let (scene, tf) = (
        foxglove::scene_update_schema(),
        foxglove::frame_transform_schema(),
    );
    let ts = s.controller.ts;
    let mut ch = Channels {
        w: &mut w,
        schemas: BTreeMap::new(),
    };
    let once = |v: Value| std::iter::once((0, scene_update(vec![v])));
    let mut sources = vec![
        source(
            &mut ch,
            "/scene/map",
            &scene,
            once(scene::geometry(&safety)),
        )?,
        source(
            &mut ch,
            "/scene/vehicle",
            &scene,
            once(scene::vehicle(pos.placement(), pos.size())),
        )?,
        source(
            &mut ch,
            "/scene/path",
            &scene,
            once(scene::path(pos.samples())),
        )?,
        source(
            &mut ch,
            "/state",
            &plain::state_schema(),
            plain::states(&rec.traj, pos.outputs()),
        )?,
        source(
            &mut ch,
            "/input",
            &plain::input_schema(),
            plain::inputs(&rec.traj),
        )?,
        source(&mut ch, "/tf", &tf, pos.transforms(&rec.traj))?,
    ];
    if let Some(t) = &telemetry {
        let schema = t.schema(
            "tmpc.Telemetry",
            "One controller step: a row of controller.csv",
        );
        sources.push(source(
            &mut ch,
            "/telemetry",
            &schema,
            plain::telemetry(t, ts),
        )?);
        sources.push(source(
            &mut ch,
            "/scene/setpoints",
            &scene,
            pos.setpoints(t, ts),
        )?);
    }
    if let Some(sets) = &sets {
        let items = sets.iter().map(move |set| {
            let t = log_time(set.seq as f64 * ts);
            (t, scene_update(vec![scene::sensed(t, &set.spheres)]))
        });
        sources.push(source(&mut ch, "/scene/obstacles", &scene, items)?);
    }
    let messages = drain(&mut w, sources)?;
    w.write_metadata(&metadata(s))?;
    w.finish()?;
    let bytes = w.into_inner().into_inner();
    let path = out.join(FILE);
    write_atomic(&path, &bytes).with_context(|| format!("write {}", path.display()))?;
    Ok(Written {
        bytes: bytes.len() as u64,
        messages,
    })
}
