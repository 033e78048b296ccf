#!/usr/bin/env python3
"""A plant process written in Python: a cart in the plane, over iceoryx2.

It replaces `plant-sim` for a scenario whose `[plant]` section says
`command = ["python3", "plant.py", ...]`; the supervisor runs it in the
scenario's folder with `--scenario FILE --prefix P --out DIR` appended. The
contract it follows is `docs/plant-contract.md`; the wire types come from
`common/python/wire.py` (the ctypes mirror of `common/src/msg.rs`, checked
against Rust by a test), imported by path relative to this file.

Model (the plant's own; the controller predicts with the scenario's
`[plant.linear]` matrices):

    x = [px, py, vx, vy] (m, m/s),  u = [ax, ay] (m/s^2),  y = [px, py]
    d/dt p = v,   d/dt v = sat(u) - c * v

`c` (`--drag`, 1/s, default 0) is viscous drag that the linear prediction
model does not know about. At rest v = 0, so drag causes no steady-state
offset, only a transient mismatch. With `c = 0` the model equals the double
integrator of the scenario. Integration: classical RK4, `plant.substeps`
steps per sample, input held (zero-order hold) over the sample.

Protocol: lockstep only (docs/plant-contract.md §4). For k = 0, 1, ...:
publish State k, wait for the Input with seq == k (re-publishing State k every
100 ms; timeout `run.lockstep_timeout_ms`, at least 10 s for k = 0; on a
timeout hold the last input, after 3 consecutive misses the safe input),
apply it, integrate to k+1.

Run token: the supervisor puts TMPC_RUN_TOKEN in the environment. Every State
carries it, and only an Input with the same token is obeyed (without the
variable, token 0, every sender is obeyed). A foreign, malformed or unexpected
input is counted and never ends the wait for the controller's answer, except a
malformed one from the publisher whose input was applied last (the controller
itself is broken: it is rejected at once and the last good input held). When k*Ts >= run.duration_s: publish the final
state with FLAG_FINAL, write trajectory.csv and plant_summary.json, exit 0.

Exit codes: 0 done, 2 bad arguments/scenario or iceoryx2 missing, 1 runtime error.
"""
import argparse
import ctypes
import json
import logging
import math
import os
import sys
import time
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent / "common" / "python"))
import wire  # noqa: E402  (the repo's ctypes mirror of common/src/msg.rs)

log = logging.getLogger("python-plant")

NX, NU = 4, 2
REPUBLISH_S = 0.1
FIRST_TIMEOUT_MIN_S = 10.0
MISSES_BEFORE_SAFE = 3
# trajectory.csv flag bits (docs/plant-contract.md §7)
F_SATURATED, F_MISSED, F_REJECTED, F_SAFE = 1, 2, 4, 8


def import_iceoryx2():
    try:
        import iceoryx2  # noqa: F401
    except ImportError as e:
        sys.stderr.write(
            f"python-plant: the iceoryx2 Python package is not importable ({e}).\n"
            "Install it with: python3 -m pip install iceoryx2==0.10.0\n"
        )
        sys.exit(2)
    return iceoryx2


class ScenarioError(Exception):
    pass


TOKEN_ENV = "TMPC_RUN_TOKEN"


def run_token() -> int:
    """The run token from the environment: 0 if unset, else a non-zero decimal u64."""
    v = os.environ.get(TOKEN_ENV)
    if v is None:
        return 0
    try:
        t = int(v.strip(), 10)
    except ValueError:
        t = 0
    if not 0 < t < 2**64:
        raise ScenarioError(f"{TOKEN_ENV} = {v!r} is not a non-zero decimal 64-bit integer")
    return t


class Settings:
    """What the plant needs from the scenario (the same keys plant-sim reads)."""

    def __init__(self, path: Path):
        try:
            with open(path, "rb") as f:
                d = tomllib.load(f)
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ScenarioError(f"cannot read scenario {path}: {e}") from e
        self.name = path.stem
        try:
            run, plant, ctrl = d["run"], d["plant"], d["controller"]
            self.duration_s = float(run["duration_s"])
            self.mode = run.get("mode", "lockstep")
            self.timeout_s = float(run.get("lockstep_timeout_ms", 2000.0)) * 1e-3
            self.ts = float(ctrl["ts"])
            self.x0 = [float(v) for v in plant["x0"]]
            self.substeps = int(plant.get("substeps", 10))
            lin = plant.get("linear", {})
            self.u_min = [float(v) for v in lin.get("u_min", [-math.inf] * NU)]
            self.u_max = [float(v) for v in lin.get("u_max", [math.inf] * NU)]
            self.safe = [float(v) for v in plant.get("safe_input", [0.0] * NU)]
            self.failsafe = plant.get("failsafe", "constant")
            nu_pred = len(lin["b"][0]) if lin.get("b") else None
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise ScenarioError(f"scenario {path}: missing or bad key: {e!r}") from e
        if self.mode != "lockstep":
            raise ScenarioError(
                f"run.mode = {self.mode!r}: this example plant implements the lockstep protocol only"
            )
        if self.failsafe != "constant":
            raise ScenarioError(
                f"plant.failsafe = {self.failsafe!r}: this cart holds plant.safe_input only (\"constant\")"
            )
        if len(self.x0) != NX or any(not math.isfinite(v) for v in self.x0):
            raise ScenarioError(f"plant.x0 = {self.x0}: must be {NX} finite numbers [px, py, vx, vy]")
        if nu_pred is not None and (len(lin["a"]) != NX or nu_pred != NU):
            raise ScenarioError(
                f"[plant.linear] has nx={len(lin['a'])}, nu={nu_pred}; this cart has nx={NX}, nu={NU}"
            )
        for name, v in (("u_min", self.u_min), ("u_max", self.u_max), ("safe_input", self.safe)):
            if len(v) != NU:
                raise ScenarioError(f"{name} = {v}: must have {NU} entries")
        if not (self.ts > 0 and math.isfinite(self.ts)):
            raise ScenarioError(f"controller.ts = {self.ts}: must be > 0")
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ScenarioError(f"run.duration_s = {self.duration_s}: must be > 0")
        if self.substeps < 1:
            raise ScenarioError(f"plant.substeps = {self.substeps}: must be >= 1")
        self.safe = [min(max(s, lo), hi) for s, lo, hi in zip(self.safe, self.u_min, self.u_max)]
        # Number of samples: the first k with k*Ts >= duration (tolerating rounding, like plant-sim).
        n = self.duration_s / self.ts
        r = round(n)
        self.n_steps = int(r) if abs(n - r) < 1e-9 * max(n, 1.0) else math.ceil(n)


class Cart:
    """d/dt [p; v] = [v; u - c v], RK4 with the input held."""

    def __init__(self, drag: float):
        self.c = drag

    def f(self, x, u):
        c = self.c
        return [x[2], x[3], u[0] - c * x[2], u[1] - c * x[3]]

    def rk4(self, x, u, h):
        k1 = self.f(x, u)
        k2 = self.f([x[i] + 0.5 * h * k1[i] for i in range(NX)], u)
        k3 = self.f([x[i] + 0.5 * h * k2[i] for i in range(NX)], u)
        k4 = self.f([x[i] + h * k3[i] for i in range(NX)], u)
        return [x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(NX)]


def monotonic_ns() -> int:
    """CLOCK_MONOTONIC, the clock of every stamp on the wire."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def fmt(v: float) -> str:
    return repr(float(v))


class Trajectory:
    """trajectory.csv: t,kind,seq,x0..,u0..,input_seq,flags,latency_us."""

    def __init__(self, path: Path):
        self.f = open(path, "w", buffering=1 << 16)
        cols = ["t", "kind", "seq"] + [f"x{i}" for i in range(NX)] + [f"u{i}" for i in range(NU)]
        self.f.write(",".join(cols + ["input_seq", "flags", "latency_us"]) + "\n")

    def row(self, t, kind, seq, x, u, input_seq, flags, latency_us):
        parts = [fmt(t), kind, str(seq)] + [fmt(v) for v in x]
        parts += [fmt(v) for v in u] if u is not None else [""] * NU
        parts.append("" if input_seq is None else str(input_seq))
        parts.append(str(flags))
        parts.append("" if latency_us is None else f"{latency_us:.1f}")
        self.f.write(",".join(parts) + "\n")

    def close(self):
        self.f.flush()
        self.f.close()


def percentiles(v):
    if not v:
        return None
    s = sorted(v)
    rank = lambda p: s[min(max(math.ceil(p * len(s)), 1), len(s)) - 1]  # noqa: E731 (nearest rank)
    return {"n": len(s), "p50": rank(0.5), "p99": rank(0.99), "max": s[-1]}


class Channels:
    """The plant's ports: publisher + notifier on <prefix>/state, subscriber + listener on <prefix>/input.

    The QoS must equal what common::topics uses (history 1, buffer 1, safe overflow,
    4 publishers, 8 subscribers): whoever comes first creates the service with them and
    a later opener asking for more than the creator granted is refused.
    """

    def __init__(self, iox2, prefix: str):
        self.iox2 = iox2
        self.node = (
            iox2.NodeBuilder.new().name(iox2.NodeName.new("python-plant")).create(iox2.ServiceType.Ipc)
        )
        self.state_pub, self.state_notifier = self._open(f"{prefix}/state", wire.State, sender=True)
        self.input_sub, self.input_listener = self._open(f"{prefix}/input", wire.Input, sender=False)
        self.ws = iox2.WaitSetBuilder.new().create(iox2.ServiceType.Ipc)
        self.guard = self.ws.attach_notification(self.input_listener)

    def _open(self, name, payload, sender):
        iox2 = self.iox2
        sname = iox2.ServiceName.new(name)
        svc = (
            self.node.service_builder(sname)
            .publish_subscribe(payload)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(True)
            .max_publishers(4)
            .max_subscribers(8)
            .open_or_create()
        )
        ev = self.node.service_builder(sname).event().open_or_create()
        if sender:
            return svc.publisher_builder().create(), ev.notifier_builder().create()
        return svc.subscriber_builder().create(), ev.listener_builder().create()

    def publish(self, msg):
        msg.stamp_ns = monotonic_ns()
        self.state_pub.send_copy(msg)
        try:
            self.state_notifier.notify()
        except Exception as e:  # a missed event deadline is reported after delivery; not a failure
            log.debug("notify: %s", e)

    def wait(self, timeout_s: float) -> bool:
        """Sleeps until an input event or the timeout; False on SIGINT/SIGTERM."""
        iox2 = self.iox2
        ms = max(0, math.ceil(timeout_s * 1e3))
        _, result = self.ws.wait_and_process_with_timeout(iox2.Duration.from_millis(ms))
        self.input_listener.try_wait()  # consume the wake-up events
        return result not in (iox2.WaitSetRunResult.TerminationRequest, iox2.WaitSetRunResult.Interrupt)

    def inputs(self):
        """Yields (copy, publisher id) of every pending Input, oldest first."""
        while True:
            s = self.input_sub.receive()
            if s is None:
                return
            msg = wire.Input()
            ctypes.memmove(ctypes.byref(msg), s.payload_ptr, ctypes.sizeof(msg))
            publisher = s.header.publisher_id.value
            s.delete()
            yield msg, publisher


def check_input(inp) -> str | None:
    """Input.check of common::msg: dimension, status code, finite values. Returns the reason or None."""
    if inp.dim != NU:
        return f"Input.dim = {inp.dim} (expected {NU})"
    if inp.status not in (wire.OPTIMAL, wire.ITERATION_LIMIT, wire.DEADLINE_FALLBACK, wire.SAFE_STOP):
        return f"unknown status code {inp.status}"
    for i in range(NU):
        if not math.isfinite(inp.u[i]):
            return f"Input.u[{i}] = {inp.u[i]} is not finite"
    return None


def run(st: Settings, drag: float, prefix: str, out: Path, iox2, token: int) -> int:
    out.mkdir(parents=True, exist_ok=True)
    model = Cart(drag)
    ch = Channels(iox2, prefix)
    traj = Trajectory(out / "trajectory.csv")
    log.info("python plant: %s, %d steps of %g s, prefix %s, drag %g", st.name, st.n_steps, st.ts, prefix, drag)

    x = list(st.x0)
    u = list(st.safe)         # held input
    last_good = list(st.safe)
    consecutive_misses = 0
    c = dict(steps=0, inputs_applied=0, saturations=0, rejections=0, misses=0, safe_holds=0,
             inputs_received=0, stale_inputs=0, republished=0)
    discarded = dict(foreign_token=0, malformed=0, wrong_seq=0)
    controller = None         # publisher of the last applied input
    latencies = []
    end = "duration"
    h = st.ts / st.substeps
    msg = wire.State()
    msg.dim = NX
    msg.token = token

    def fill(k, flags):
        msg.seq = k
        msg.t_sim_ns = round(k * st.ts * 1e9)
        msg.flags = flags
        for i in range(NX):
            msg.x[i] = x[i]

    k = 0
    while k < st.n_steps:
        fill(k, 0)
        ch.publish(msg)
        start = time.monotonic()
        limit = max(st.timeout_s, FIRST_TIMEOUT_MIN_S) if k == 0 else st.timeout_s
        deadline = start + limit
        next_rep = start + REPUBLISH_S
        answer = None             # the valid input for step k
        invalid = None            # else a malformed one, to reject at the end of the wait
        settled = False
        alive = True
        while True:
            for inp, publisher in ch.inputs():
                c["inputs_received"] += 1
                if token and inp.token != token:
                    discarded["foreign_token"] += 1
                    continue
                now_ns = monotonic_ns()
                lat = (now_ns - inp.state_stamp_ns) * 1e-3 if 0 < inp.state_stamp_ns <= now_ns else None
                if lat is not None:
                    latencies.append(lat)
                if inp.seq < k:
                    c["stale_inputs"] += 1
                elif inp.seq > k:
                    discarded["wrong_seq"] += 1
                elif check_input(inp) is not None:
                    discarded["malformed"] += 1
                    invalid = invalid or (inp, lat)
                    if publisher == controller:  # the controller itself is broken: stop waiting
                        invalid, settled = (inp, lat), True
                elif answer is None:
                    answer, settled = (inp, lat, publisher), True
            if settled:
                break
            now = time.monotonic()
            if now >= deadline:
                break
            if now >= next_rep:
                ch.publish(msg)  # same seq and values, fresh stamp
                c["republished"] += 1
                next_rep += REPUBLISH_S
            if not ch.wait(min(deadline, next_rep) - time.monotonic()):
                alive = False
                break
        if not alive:
            end = "signal"
            break
        lat = None
        input_seq = None
        if answer is not None or invalid is not None:
            if answer is not None:
                inp, lat, controller = answer
            else:
                inp, lat = invalid
            input_seq = inp.seq
            reason = check_input(inp)
            consecutive_misses = 0
            if reason is None:
                sat = False
                for i in range(NU):
                    v = min(max(inp.u[i], st.u_min[i]), st.u_max[i])
                    sat |= v != inp.u[i]
                    u[i] = v
                last_good = list(u)
                c["inputs_applied"] += 1
                flags = 0
                if sat:
                    c["saturations"] += 1
                    flags = F_SATURATED
            else:
                log.warning("input %d rejected: %s", inp.seq, reason)
                c["rejections"] += 1
                u = list(last_good)
                flags = F_REJECTED
        else:
            log.warning("no input for state %d within %.3f s; holding", k, limit)
            c["misses"] += 1
            consecutive_misses += 1
            if consecutive_misses >= MISSES_BEFORE_SAFE:
                c["safe_holds"] += 1
                u = list(st.safe)
                flags = F_MISSED | F_SAFE
            else:
                u = list(last_good)
                flags = F_MISSED
        traj.row(k * st.ts, "sample", k, x, u, input_seq, flags, lat)
        for j in range(1, st.substeps + 1):
            x = model.rk4(x, u, h)
            if j < st.substeps:
                traj.row(k * st.ts + j * h, "sub", k, x, u, input_seq, flags, None)
        k += 1
        c["steps"] += 1
        if any(not math.isfinite(v) for v in x):
            log.error("state diverged at step %d: %s", k, x)
            end = "diverged"
            break

    # The final state: FLAG_FINAL tells the controller and the lidar to exit.
    fill(k, wire.STATE_FLAG_FINAL)
    traj.row(k * st.ts, "sample", k, x, None, None, 0, None)
    traj.close()
    ch.publish(msg)
    summary = dict(scenario=st.name, mode="lockstep", model=f"python cart2d (drag {drag} 1/s)",
                   ts=st.ts, substeps=st.substeps, t_end=k * st.ts, end=end, **c, overruns=0,
                   jitter_us=None, latency_us=percentiles(latencies), discarded_inputs=discarded,
                   final_state=x)
    (out / "plant_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    log.info("python plant finished: %d steps, %d misses, end %s", c["steps"], c["misses"], end)
    # Keep the publisher alive a moment so that the FINAL sample surely reaches the subscribers.
    time.sleep(0.2)
    return 1 if end == "diverged" else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True, type=Path, help="scenario file (TOML)")
    ap.add_argument("--prefix", help="service prefix [default: tmpc/<scenario name>]")
    ap.add_argument("--out", type=Path, help="output folder [default: ../runs/<scenario name>]")
    ap.add_argument("--check", action="store_true", help="validate, print OK <scenario>, exit")
    ap.add_argument("--drag", type=float, default=0.0, help="viscous drag c of the cart, 1/s (default 0)")
    a = ap.parse_args(argv)
    logging.basicConfig(stream=sys.stderr, level=os.environ.get("PLANT_LOG", "INFO"),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        st = Settings(a.scenario)
        token = run_token()
        if not (math.isfinite(a.drag) and a.drag >= 0):
            raise ScenarioError(f"--drag {a.drag}: must be finite and >= 0")
    except ScenarioError as e:
        sys.stderr.write(f"error: {e}\n")
        return 2
    if a.check:
        print(f"OK {a.scenario}")
        return 0
    iox2 = import_iceoryx2()
    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    prefix = a.prefix or f"tmpc/{st.name}"
    out = a.out or (a.scenario.resolve().parent / ".." / "runs" / st.name)
    try:
        return run(st, a.drag, prefix, out, iox2, token)
    except Exception as e:  # iceoryx2 errors are exceptions named after the Rust error
        log.error("python plant failed: %s: %s", type(e).__name__, e)
        return 1


if __name__ == "__main__":
    sys.exit(main())
