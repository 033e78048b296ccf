//! The plain JSON messages for plots: `/state`, `/input` and `/telemetry`, with their
//! JSON schemas (`tmpc.State`, `tmpc.Input`, `tmpc.Telemetry`). Non-finite numbers are
//! written as `null`.

use serde_json::{Value, json};

use super::log_time;
use super::table::Table;
use crate::records::TrajRow;

fn finite(v: f64) -> Value {
    json!(v.is_finite().then_some(v))
}

fn finite_all(v: &[f64]) -> Value {
    Value::Array(v.iter().map(|x| finite(*x)).collect())
}

fn numbers() -> Value {
    json!({ "type": "array", "items": { "type": ["number", "null"] } })
}

/// The schema of `/state` messages.
pub fn state_schema() -> Value {
    json!({
        "title": "tmpc.State",
        "description": "The true state of one trajectory.csv row (sample or RK4 substep) and its output y",
        "type": "object",
        "properties": {
            "t": { "type": "number", "description": "simulation time, s" },
            "seq": { "type": "integer" },
            "kind": { "type": "string", "enum": ["sample", "sub"] },
            "x": numbers(),
            "y": numbers(),
            "flags": { "type": "integer", "description": "1 saturated, 2 missed, 4 rejected, 8 failsafe, 16 discarded" },
        },
        "required": ["t", "seq", "kind", "x", "y", "flags"],
    })
}

/// The schema of `/input` messages.
pub fn input_schema() -> Value {
    json!({
        "title": "tmpc.Input",
        "description": "The input the plant applied from one sample",
        "type": "object",
        "properties": {
            "t": { "type": "number", "description": "simulation time, s" },
            "seq": { "type": "integer" },
            "u": numbers(),
            "input_seq": { "type": ["integer", "null"], "description": "seq of the state the input answered" },
            "flags": { "type": "integer" },
            "latency_us": { "type": ["number", "null"], "description": "state send to input received, µs" },
        },
        "required": ["t", "seq", "u", "input_seq", "flags", "latency_us"],
    })
}

/// `/state`: one message per trajectory row; `ys[i]` is the output of row `i`.
pub fn states<'a>(
    traj: &'a [TrajRow],
    ys: &'a [Vec<f64>],
) -> impl Iterator<Item = (u64, Value)> + 'a {
    traj.iter().zip(ys).map(|(r, y)| {
        let msg = json!({
            "t": r.t,
            "seq": r.seq,
            "kind": if r.sample { "sample" } else { "sub" },
            "x": finite_all(&r.x),
            "y": finite_all(y),
            "flags": r.flags,
        });
        (log_time(r.t), msg)
    })
}

/// True for a sample row that applied an input (the final sample has none).
pub fn has_input(r: &TrajRow) -> bool {
    r.sample && !r.u.is_empty() && r.u.iter().all(|v| v.is_finite())
}

/// `/input`: one message per sample row with an applied input.
pub fn inputs(traj: &[TrajRow]) -> impl Iterator<Item = (u64, Value)> + '_ {
    traj.iter().filter(|r| has_input(r)).map(|r| {
        let msg = json!({
            "t": r.t,
            "seq": r.seq,
            "u": finite_all(&r.u),
            "input_seq": r.input_seq,
            "flags": r.flags,
            "latency_us": r.latency_us,
        });
        (log_time(r.t), msg)
    })
}

/// The simulation time of controller row `i`: its `t`, else seq·Ts.
pub fn step_time(t: &Table, i: usize, ts: f64) -> u64 {
    let v = t.number(i, "t");
    if v.is_finite() {
        log_time(v)
    } else {
        log_time(t.number(i, "seq") * ts)
    }
}

/// `/telemetry`: one message per controller row, every column.
pub fn telemetry(t: &Table, ts: f64) -> impl Iterator<Item = (u64, Value)> + '_ {
    (0..t.len()).map(move |i| (step_time(t, i, ts), t.object(i)))
}
