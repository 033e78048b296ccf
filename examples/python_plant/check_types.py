#!/usr/bin/env python3
"""Shows that iceoryx2 refuses a Python payload whose layout or type name differs.

    python3 check_types.py --prefix P [--expect-seq K]

`<P>/state` must already exist (created by a Rust `common::topics::Sender<StateTopic>`
or by a plant). The script

1. opens it with the correct `wire.State` and reads the newest sample (history 1);
   with `--expect-seq K` it checks seq == K, dim == 4 and x[i] == i + 0.5;
2. tries to open it with wrong payload types, each of which must be refused with
   `IncompatibleTypes`: a wrong size (15 doubles instead of 16), a wrong type name
   (`State` instead of `tmpc::State`), and the right size with a larger alignment
   (16 instead of 8);
3. notes that a struct with the same name, size and alignment but reordered
   fields IS accepted: iceoryx2 compares the type name, the size and the
   alignment (an opener's alignment may be smaller than the creator's, not
   larger), never the fields, which is why `wire.py` itself is checked field by
   field against Rust by a test (`common` crate, `ctypes_mirror_matches`).

Output: one line per case, `OK correct ...`, `REFUSED <case>: <error>` or
`ACCEPTED <case>`. Exit codes: 0 all as expected; 2 iceoryx2 not importable or
bad arguments; 3 a wrong payload type was accepted; 4 the correct type was
refused; 5 the sample read back does not have the expected values.
"""
import argparse
import ctypes
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "common" / "python"))
import wire  # noqa: E402

try:
    import iceoryx2 as iox2
except ImportError as e:
    sys.stderr.write(
        f"check_types: the iceoryx2 Python package is not importable ({e}).\n"
        "Install it with: python3 -m pip install iceoryx2==0.10.0\n"
    )
    sys.exit(2)


def variant(name, fields, type_name):
    ns = {"_fields_": fields, "type_name": staticmethod(lambda: type_name)}
    return type(name, (ctypes.Structure,), ns)


F = wire.State._fields_
WRONG = {
    # 15 doubles: 152 bytes instead of 160.
    "wrong-size": variant("StateShort", F[:-1] + [("x", ctypes.c_double * 15)], "tmpc::State"),
    # Right layout, name without the namespace.
    "wrong-name": variant("StateBadName", F, "State"),
    # 160 bytes but alignment 16: x[0], x[1] replaced by one long double.
    "wrong-alignment": variant(
        "StateAligned16",
        F[:-1] + [("x01", ctypes.c_longdouble), ("x", ctypes.c_double * 14)],
        "tmpc::State",
    ),
}
# Same name, size, alignment; fields swapped: not detectable by iceoryx2.
REORDERED = variant("StateReordered", [F[1], F[0]] + F[2:], "tmpc::State")


def open_state(node, name, payload):
    return (
        node.service_builder(iox2.ServiceName.new(name))
        .publish_subscribe(payload)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(True)
        .max_publishers(4)
        .max_subscribers(8)
        .open_or_create()
    )


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--prefix", required=True)
    ap.add_argument("--expect-seq", type=int)
    a = ap.parse_args()
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = iox2.NodeBuilder.new().name(iox2.NodeName.new("check-types")).create(iox2.ServiceType.Ipc)
    name = f"{a.prefix}/state"

    try:
        svc = open_state(node, name, wire.State)
    except Exception as e:
        print(f"FAILED correct wire.State refused: {type(e).__name__}: {e}")
        return 4
    sub = svc.subscriber_builder().create()
    # A late subscriber gets the history sample when the publisher next sends or updates its
    # connections (a lockstep plant re-publishes every 100 ms), so poll for up to 3 s.
    sample = None
    for _ in range(300 if a.expect_seq is not None else 0):
        sample = sub.receive()
        if sample is not None:
            break
        time.sleep(0.01)
    if a.expect_seq is not None:
        if sample is None:
            print("FAILED no sample received with the correct type (history 1 expected one)")
            return 5
        s = sample.payload().contents
        got = (s.seq, s.dim, [s.x[i] for i in range(4)])
        want = (a.expect_seq, 4, [i + 0.5 for i in range(4)])
        if got != want:
            print(f"FAILED read {got}, expected {want}")
            return 5
        print(f"OK correct wire.State ({ctypes.sizeof(wire.State)} B) read seq={s.seq} x[0..4]={got[2]}")
    else:
        print(f"OK correct wire.State ({ctypes.sizeof(wire.State)} B) opened")

    status = 0
    for case, t in WRONG.items():
        what = f"(type_name {t.type_name()!r}, size {ctypes.sizeof(t)}, align {ctypes.alignment(t)})"
        try:
            open_state(node, name, t)
        except Exception as e:
            msg = str(e)
            if "IncompatibleTypes" in msg:
                print(f"REFUSED {case} {what}: {type(e).__name__}: {msg}")
            else:
                print(f"REFUSED {case} {what} but not with IncompatibleTypes: {type(e).__name__}: {msg}")
                status = 3
            continue
        print(f"ACCEPTED {case} {what}: a wrong payload type would be misread")
        status = 3
    try:
        open_state(node, name, REORDERED)
        print("ACCEPTED reordered-fields (same name, size, alignment): not detectable by iceoryx2; "
              "wire.py is checked field by field against Rust by the test ctypes_mirror_matches (common/src/tests.rs)")
    except Exception as e:
        print(f"NOTE reordered-fields refused: {e}")
    return status


if __name__ == "__main__":
    sys.exit(main())
