"""ctypes mirror of the Rust wire messages in `common/src/msg.rs`.

Plants and tools written in Python use these classes as iceoryx2 payloads
(the `iceoryx2` PyPI package reads `type_name()`); the Rust test
`ctypes_mirror_matches` of the `common` crate checks sizes, alignments,
offsets and names against the Rust definitions, so a drift on either side
fails CI.

Running `python3 wire.py` prints the layout as JSON.
"""
import ctypes
import json

MAX_STATE = 16
MAX_INPUT = 8
MAX_OUTPUT = 8
MAX_OBSTACLES = 32

# InputStatus
OPTIMAL, ITERATION_LIMIT, DEADLINE_FALLBACK, SAFE_STOP = 0, 1, 2, 3
# ObstacleKind
SPHERE, BOX, ELLIPSOID = 0, 1, 2
# State flags
STATE_FLAG_FINAL = 1


class State(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("t_sim_ns", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("token", ctypes.c_uint64),
        ("dim", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("x", ctypes.c_double * MAX_STATE),
    ]

    @staticmethod
    def type_name() -> str:
        return "tmpc::State"


class Input(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("state_stamp_ns", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("solve_ns", ctypes.c_uint64),
        ("token", ctypes.c_uint64),
        ("dim", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("u", ctypes.c_double * MAX_INPUT),
    ]

    @staticmethod
    def type_name() -> str:
        return "tmpc::Input"


class Obstacle(ctypes.Structure):
    _fields_ = [
        ("kind", ctypes.c_uint32),
        ("source_id", ctypes.c_uint32),
        ("center", ctypes.c_double * 3),
        ("radius", ctypes.c_double),
        ("half_extents", ctypes.c_double * 3),
        ("matrix", ctypes.c_double * 9),
    ]

    @staticmethod
    def type_name() -> str:
        return "tmpc::Obstacle"


class ObstacleSet(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("token", ctypes.c_uint64),
        ("count", ctypes.c_uint32),
        ("overflow", ctypes.c_uint32),
        ("items", Obstacle * MAX_OBSTACLES),
    ]

    @staticmethod
    def type_name() -> str:
        return "tmpc::ObstacleSet"


class SetPoint(ctypes.Structure):
    _fields_ = [
        ("stamp_ns", ctypes.c_uint64),
        ("dim", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("y", ctypes.c_double * MAX_OUTPUT),
    ]

    @staticmethod
    def type_name() -> str:
        return "tmpc::SetPoint"


class Telemetry(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("solve_ns", ctypes.c_uint64),
        ("status", ctypes.c_uint32),
        ("sqp_iters", ctypes.c_uint32),
        ("qp_iters", ctypes.c_uint32),
        ("n_obstacles", ctypes.c_uint32),
        ("ny", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("cost", ctypes.c_double),
        ("cost_stage", ctypes.c_double),
        ("cost_offset", ctypes.c_double),
        ("cost_avoid", ctypes.c_double),
        ("y_a", ctypes.c_double * MAX_OUTPUT),
        ("target", ctypes.c_double * MAX_OUTPUT),
    ]

    @staticmethod
    def type_name() -> str:
        return "tmpc::Telemetry"


ALL = [State, Input, Obstacle, ObstacleSet, SetPoint, Telemetry]


def layout():
    """{class name: {type_name, size, align, fields: {name: offset}}}."""
    return {
        cls.__name__: {
            "type_name": cls.type_name(),
            "size": ctypes.sizeof(cls),
            "align": ctypes.alignment(cls),
            "fields": {name: getattr(cls, name).offset for name, _ in cls._fields_},
        }
        for cls in ALL
    }


if __name__ == "__main__":
    print(json.dumps(layout(), indent=1, sort_keys=True))
