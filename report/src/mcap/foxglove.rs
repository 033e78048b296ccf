//! Foxglove's well-known message types in their JSON encoding: `foxglove.SceneUpdate`
//! (the 3D panel's cubes, spheres and lines) and `foxglove.FrameTransform` (the vehicle's
//! pose), with JSON schemas of the same names.
//!
//! Foxglove recognises these types by the schema name; the schema text describes the
//! fields we write, so message paths autocomplete. Every field the type requires is
//! written (empty lists for the unused primitive kinds).

use serde_json::{Value, json};

/// Schema name of a scene update.
pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";
/// Schema name of a frame transform.
pub const FRAME_TRANSFORM: &str = "foxglove.FrameTransform";

/// The fixed frame every scene entity is drawn in.
pub const MAP_FRAME: &str = "map";
/// The vehicle's frame (its pose relative to [`MAP_FRAME`]).
pub const VEHICLE_FRAME: &str = "vehicle";

/// A Foxglove time or duration `{sec, nsec}` of `ns` nanoseconds.
pub fn time(ns: u64) -> Value {
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

/// An RGBA colour, components in [0, 1].
pub fn color(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({ "r": r, "g": g, "b": b, "a": a })
}

/// A point or vector.
pub fn vec3(p: [f64; 3]) -> Value {
    json!({ "x": p[0], "y": p[1], "z": p[2] })
}

/// A quaternion `[x, y, z, w]`.
pub fn quat(q: [f64; 4]) -> Value {
    json!({ "x": q[0], "y": q[1], "z": q[2], "w": q[3] })
}

/// The identity rotation.
pub const IDENTITY: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

/// A pose.
pub fn pose(p: [f64; 3], q: [f64; 4]) -> Value {
    json!({ "position": vec3(p), "orientation": quat(q) })
}

/// A box of full extents `size` centred at `p`.
pub fn cube(p: [f64; 3], q: [f64; 4], size: [f64; 3], c: &Value) -> Value {
    json!({ "pose": pose(p, q), "size": vec3(size), "color": c })
}

/// A ball of radius `r` centred at `p`.
pub fn sphere(p: [f64; 3], r: f64, c: &Value) -> Value {
    let d = 2.0 * r;
    json!({ "pose": pose(p, IDENTITY), "size": vec3([d, d, d]), "color": c })
}

/// How a line primitive joins its points.
#[derive(Debug, Clone, Copy)]
pub enum LineType {
    /// Consecutive points joined.
    Strip = 0,
    /// Consecutive points joined, the last to the first.
    Loop = 1,
    /// Pairs of points, each pair one segment.
    List = 2,
}

/// A line through `points` in the entity's frame; `thickness` in pixels.
pub fn line(kind: LineType, points: &[[f64; 3]], thickness: f64, c: &Value) -> Value {
    json!({
        "type": kind as u8,
        "pose": pose([0.0; 3], IDENTITY),
        "thickness": thickness,
        "scale_invariant": true,
        "points": points.iter().map(|p| vec3(*p)).collect::<Vec<_>>(),
        "color": c,
        "colors": [],
        "indices": [],
    })
}

/// The primitives of one entity.
#[derive(Debug, Default)]
pub struct Primitives {
    /// Cube primitives ([`cube()`]).
    pub cubes: Vec<Value>,
    /// Sphere primitives ([`sphere()`]).
    pub spheres: Vec<Value>,
    /// Line primitives ([`line()`]).
    pub lines: Vec<Value>,
}

/// A scene entity `id` in `frame`, shown until replaced by the next entity of that id.
/// `frame_locked`: follows `frame` as it moves (the vehicle's body).
pub fn entity(ns: u64, frame: &str, id: &str, frame_locked: bool, p: Primitives) -> Value {
    json!({
        "timestamp": time(ns),
        "frame_id": frame,
        "id": id,
        "lifetime": time(0),
        "frame_locked": frame_locked,
        "metadata": [],
        "arrows": [],
        "cubes": p.cubes,
        "spheres": p.spheres,
        "cylinders": [],
        "lines": p.lines,
        "triangles": [],
        "texts": [],
        "models": [],
    })
}

/// A scene update carrying `entities` (no deletions: each entity replaces its id).
pub fn scene_update(entities: Vec<Value>) -> Value {
    json!({ "deletions": [], "entities": entities })
}

/// The pose of [`VEHICLE_FRAME`] in [`MAP_FRAME`] at `ns`.
pub fn frame_transform(ns: u64, p: [f64; 3], q: [f64; 4]) -> Value {
    json!({
        "timestamp": time(ns),
        "parent_frame_id": MAP_FRAME,
        "child_frame_id": VEHICLE_FRAME,
        "translation": vec3(p),
        "rotation": quat(q),
    })
}

/// The quaternion of roll–pitch–yaw angles (ZYX: R = Rz(yaw)·Ry(pitch)·Rx(roll)).
pub fn quat_from_rpy(rpy: [f64; 3]) -> [f64; 4] {
    let (sr, cr) = (0.5 * rpy[0]).sin_cos();
    let (sp, cp) = (0.5 * rpy[1]).sin_cos();
    let (sy, cy) = (0.5 * rpy[2]).sin_cos();
    [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]
}

/// The quaternion of a rotation matrix (rows; box → world), by the largest of the four
/// squared components (numerically safe for every rotation).
pub fn quat_from_matrix(m: [[f64; 3]; 3]) -> [f64; 4] {
    let tr = m[0][0] + m[1][1] + m[2][2];
    let q = if tr > 0.0 {
        let s = 2.0 * (tr + 1.0).sqrt();
        [
            (m[2][1] - m[1][2]) / s,
            (m[0][2] - m[2][0]) / s,
            (m[1][0] - m[0][1]) / s,
            0.25 * s,
        ]
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = 2.0 * (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt();
        [
            0.25 * s,
            (m[0][1] + m[1][0]) / s,
            (m[0][2] + m[2][0]) / s,
            (m[2][1] - m[1][2]) / s,
        ]
    } else if m[1][1] > m[2][2] {
        let s = 2.0 * (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt();
        [
            (m[0][1] + m[1][0]) / s,
            0.25 * s,
            (m[1][2] + m[2][1]) / s,
            (m[0][2] - m[2][0]) / s,
        ]
    } else {
        let s = 2.0 * (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt();
        [
            (m[0][2] + m[2][0]) / s,
            (m[1][2] + m[2][1]) / s,
            0.25 * s,
            (m[1][0] - m[0][1]) / s,
        ]
    };
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if n.is_finite() && n > 0.0 {
        q.map(|v| v / n)
    } else {
        IDENTITY
    }
}

fn obj(title: &str, props: Value, required: &[&str]) -> Value {
    json!({ "title": title, "type": "object", "properties": props, "required": required })
}

fn num() -> Value {
    json!({ "type": "number" })
}

fn time_schema() -> Value {
    obj(
        "time",
        json!({ "sec": { "type": "integer", "minimum": 0 },
                "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 } }),
        &["sec", "nsec"],
    )
}

fn vec3_schema() -> Value {
    obj(
        "foxglove.Vector3",
        json!({ "x": num(), "y": num(), "z": num() }),
        &["x", "y", "z"],
    )
}

fn quat_schema() -> Value {
    obj(
        "foxglove.Quaternion",
        json!({ "x": num(), "y": num(), "z": num(), "w": num() }),
        &["x", "y", "z", "w"],
    )
}

fn color_schema() -> Value {
    obj(
        "foxglove.Color",
        json!({ "r": num(), "g": num(), "b": num(), "a": num() }),
        &["r", "g", "b", "a"],
    )
}

fn pose_schema() -> Value {
    obj(
        "foxglove.Pose",
        json!({ "position": vec3_schema(), "orientation": quat_schema() }),
        &["position", "orientation"],
    )
}

fn array_of(items: Value) -> Value {
    json!({ "type": "array", "items": items })
}

/// The JSON schema of `foxglove.SceneUpdate`, restricted to the primitives we write
/// (cubes, spheres, lines); the other primitive lists are written empty.
pub fn scene_update_schema() -> Value {
    let shape = |title: &str| {
        obj(
            title,
            json!({ "pose": pose_schema(), "size": vec3_schema(), "color": color_schema() }),
            &["pose", "size", "color"],
        )
    };
    let line = obj(
        "foxglove.LinePrimitive",
        json!({
            "type": { "type": "integer", "minimum": 0, "maximum": 2,
                      "description": "0 line strip, 1 line loop, 2 line list" },
            "pose": pose_schema(),
            "thickness": num(),
            "scale_invariant": { "type": "boolean" },
            "points": array_of(vec3_schema()),
            "color": color_schema(),
            "colors": array_of(color_schema()),
            "indices": array_of(json!({ "type": "integer", "minimum": 0 })),
        }),
        &[
            "type",
            "pose",
            "thickness",
            "scale_invariant",
            "points",
            "color",
            "colors",
            "indices",
        ],
    );
    let any_list = array_of(json!({ "type": "object" }));
    let entity = obj(
        "foxglove.SceneEntity",
        json!({
            "timestamp": time_schema(),
            "frame_id": { "type": "string" },
            "id": { "type": "string" },
            "lifetime": time_schema(),
            "frame_locked": { "type": "boolean" },
            "metadata": any_list,
            "arrows": any_list,
            "cubes": array_of(shape("foxglove.CubePrimitive")),
            "spheres": array_of(shape("foxglove.SpherePrimitive")),
            "cylinders": any_list,
            "lines": array_of(line),
            "triangles": any_list,
            "texts": any_list,
            "models": any_list,
        }),
        &["timestamp", "frame_id", "id", "lifetime", "frame_locked"],
    );
    let mut s = obj(
        SCENE_UPDATE,
        json!({ "deletions": any_list, "entities": array_of(entity) }),
        &["deletions", "entities"],
    );
    s["description"] = json!("An update to the entities displayed in a 3D scene");
    s
}

/// The JSON schema of `foxglove.FrameTransform`.
pub fn frame_transform_schema() -> Value {
    let mut s = obj(
        FRAME_TRANSFORM,
        json!({
            "timestamp": time_schema(),
            "parent_frame_id": { "type": "string" },
            "child_frame_id": { "type": "string" },
            "translation": vec3_schema(),
            "rotation": quat_schema(),
        }),
        &[
            "timestamp",
            "parent_frame_id",
            "child_frame_id",
            "translation",
            "rotation",
        ],
    );
    s["description"] = json!("A transform between two reference frames in 3D space");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rot(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
        // v' = q v q*, expanded.
        let [x, y, z, w] = q;
        let m = [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
            ],
            [
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
            ],
            [
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ];
        [0, 1, 2].map(|i| (0..3).map(|j| m[i][j] * v[j]).sum())
    }

    #[test]
    fn quaternions_of_angles_and_matrices_agree() {
        // A yaw of 90°: x → y.
        let q = quat_from_rpy([0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        let v = rot(q, [1.0, 0.0, 0.0]);
        assert!((v[0]).abs() < 1e-12 && (v[1] - 1.0).abs() < 1e-12, "{v:?}");
        // A pitch of 90°: x → −z (right-handed about y).
        let q = quat_from_rpy([0.0, std::f64::consts::FRAC_PI_2, 0.0]);
        let v = rot(q, [1.0, 0.0, 0.0]);
        assert!((v[2] + 1.0).abs() < 1e-12, "{v:?}");
        // The matrix of a rotation gives back its quaternion (up to sign).
        for rpy in [[0.3, -0.2, 2.5], [3.0, 0.1, -3.0], [0.0, 0.0, 3.1]] {
            let q = quat_from_rpy(rpy);
            let cols = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]].map(|e| rot(q, e));
            let m = [0, 1, 2].map(|i| [cols[0][i], cols[1][i], cols[2][i]]);
            let p = quat_from_matrix(m);
            let dot: f64 = (0..4).map(|i| p[i] * q[i]).sum();
            assert!((dot.abs() - 1.0).abs() < 1e-9, "{rpy:?}: {p:?} vs {q:?}");
        }
    }

    #[test]
    fn times_split_into_seconds_and_nanoseconds() {
        assert_eq!(
            time(2_500_000_001),
            json!({ "sec": 2, "nsec": 500_000_001 })
        );
        let e = entity(0, MAP_FRAME, "a", false, Primitives::default());
        for k in ["arrows", "cubes", "spheres", "cylinders", "lines", "texts"] {
            assert!(e[k].is_array(), "{k}");
        }
    }
}
