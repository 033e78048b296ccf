#!/usr/bin/env python3
"""Our controller against the paper's toolchain (CasADi + IPOPT).

For each scenario this runs `cargo run --release -p controller --example export_steps`
(a closed loop of our controller that records, per step, the state, target, obstacles,
wall time, iteration counts, V_N and plan, and once the problem data), then solves the
same problem P_N^O (eq. 15, cost (11)) with CasADi + IPOPT at every exported state and
prints one table of step times and optimal costs:

    python3 scripts/ipopt_compare.py scenarios/ball_plate_t1.toml scenarios/uav_cluttered.toml
    python3 scripts/ipopt_compare.py --json target/ipopt-compare/uav_cluttered.json

The NLP is ours exactly, written as the paper would in CasADi (multiple shooting,
decision variables u(0..N-1), x(1..N), theta with (x_a, u_a) = M_theta theta):

* stage cost, terminal cost ||x(N) - x_a||_P^2 (P = 0 for the terminal equality),
  offset cost ||y_a - y_t||_kappa^2, avoidance penalty sum_i mu_i [F(y_a, O_i) +
  sum_{j=0..N} F(y(j), O_i)] with F written with fmax as in the paper (max(0, g)^eps for
  keep-out regions, (prod_i max(0, g_i))^eps for the keep-in union of ellipses);
* always constraints: the dynamics, the input bounds and (x_a, u_a) in lambda Z_s;
* variant "soft" (our objective): like our Rust problem (crate docs of `controller`), the
  state bounds (one L-infinity slack per stage), the general rows (one per stage) and the
  terminal rows (one L1 slack per row) are exact penalties of weight rho = soft_weight,
  written with slacks s >= viol, s >= 0 so that the NLP is smooth with the same optimum;
* variant "hard" (the paper's eq. 15 literally): those rows are hard constraints. Where
  rho is below their multipliers the two problems differ, and "hard" gives the paper's
  answer (its V_N, evaluated with our objective, then has no soft term).

Both variants run by default (--variants soft,hard), one table row each.

Every solution (ours and IPOPT's) is then evaluated with one function that mirrors
`Problem::cost` in controller/src/problem/evaluate.rs (states re-simulated from x, exact maxima
instead of slacks). The table's relative V_N difference is (V_ipopt - V_ours) /
max(|V_ours|, 1e-6 max_k |V_ours|), positive = IPOPT worse, over the steps IPOPT solved
(the floor: at the set point both costs are ~1e-7, at the solvers' tolerance). The column
"V_N check" is the largest relative difference between that evaluation of our own plan and
the V_N our controller reported (a check of this script's objective).

IPOPT runs with its default options (as the paper: MUMPS, tol 1e-8, exact Hessian) except
print_level 0 and a wall-clock cap (--max-wall, default 5 s per solve, only to keep the run
bounded); it is warm-started (primal) from its previous solution shifted by one step
(--warm prev: unshifted). Times: perf_counter around the CasADi call, and IPOPT's own
t_wall_total. The script makes and uses a venv under target/ipopt-venv (pip install casadi
numpy). CI does not run it.
"""
import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
VENV = ROOT / "target" / "ipopt-venv"
OUT_DIR = ROOT / "target" / "ipopt-compare"


def ensure_venv():
    """Re-executes this script under target/ipopt-venv, creating it when missing."""
    py = VENV / "bin" / "python"
    if pathlib.Path(sys.prefix).resolve() == VENV.resolve():
        return
    if not py.exists():
        print(f"creating {VENV} (pip install casadi numpy)", file=sys.stderr)
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
        subprocess.run([str(py), "-m", "pip", "install", "-q", "casadi", "numpy"], check=True)
    os.execv(str(py), [str(py), __file__, *sys.argv[1:]])


def export(scenario, steps):
    """Runs our controller's closed loop and returns the path of its JSON export."""
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    out = OUT_DIR / (pathlib.Path(scenario).stem + ".json")
    cmd = ["cargo", "run", "--release", "-q", "-p", "controller", "--example", "export_steps",
           "--", str(scenario), str(out)]
    if steps is not None:
        cmd.append(str(steps))
    print("+", " ".join(cmd), file=sys.stderr)
    subprocess.run(cmd, check=True, cwd=ROOT)
    return out


class Nlp:
    """P_N^O of one exported problem, built once with CasADi (parameters: x, y_t, obstacles)."""

    def __init__(self, pr, n_slots, hard, max_wall):
        import casadi as ca
        import numpy as np

        self.ca, self.np = ca, np
        arr = lambda k: np.array(pr[k], dtype=float)
        self.pr = pr
        nx, nu, ny, nth, N = pr["nx"], pr["nu"], pr["ny"], pr["ntheta"], pr["N"]
        self.nx, self.nu, self.ny, self.nth, self.N = nx, nu, ny, nth, N
        self.A, self.B, self.C, self.D = arr("A"), arr("B"), arr("C"), arr("D")
        self.Q, self.R, self.P, self.kappa = arr("Q"), arr("R"), arr("P"), arr("kappa")
        self.Mx, self.Mu, self.My = arr("M_x"), arr("M_u"), arr("M_y")
        self.y_eq = arr("y_eq")
        inf = lambda v, s: np.array([s * np.inf if a is None else a for a in v], dtype=float)
        self.u_lo, self.u_hi = inf(pr["u_lo"], -1), inf(pr["u_hi"], 1)
        self.x_lo, self.x_hi = inf(pr["x_lo"], -1), inf(pr["x_hi"], 1)
        self.H = np.array(pr["rows_h"], dtype=float).reshape(-1, nx + nu)
        self.h = np.array(pr["rows_rhs"], dtype=float)
        t = pr["terminal"]
        self.term_eq = t["kind"] == "equality"
        self.Gx = np.array(t["g_x"], dtype=float).reshape(-1, nx)
        self.Gt = np.array(t["g_theta"], dtype=float).reshape(-1, nth)
        self.g = np.array(t["rhs"], dtype=float)
        self.lam, self.rho, self.eps = pr["lambda"], pr["soft_weight"], pr["epsilon"]
        self.outs = pr["avoid_outputs"]
        self.dd = len(self.outs)
        self.n_slots = n_slots
        self.hard = hard

        # ---- symbols: w = [u(0..N-1), x(1..N), theta, slacks], p = [x̂, y_t, obstacles]
        U = ca.SX.sym("u", nu, N)
        X = ca.SX.sym("x", nx, N)
        TH = ca.SX.sym("th", nth)
        self.has_xb = bool(np.isfinite(self.x_lo).any() or np.isfinite(self.x_hi).any())
        n_sb = N if (self.has_xb and not hard) else 0  # stage 0 is data
        n_sg = N if (len(self.h) and not hard) else 0
        n_st = 0 if hard else len(self.g)
        S = ca.SX.sym("s", n_sb + n_sg + n_st)
        X0 = ca.SX.sym("x0", nx)
        YT = ca.SX.sym("yt", ny)
        OB = ca.SX.sym("ob", (self.dd + 2) * n_slots)  # per slot: c (d), r², active
        xs = [X0] + [X[:, k] for k in range(N)]
        us = [U[:, k] for k in range(N)]
        J = self.smooth_cost(xs, us, TH, YT, OB)
        gs, lbg, ubg = [], [], []

        def row(e, lo, hi):
            gs.append(e)
            lbg.append(lo)
            ubg.append(hi)

        for k in range(N):
            for e in ca.vertsplit(X[:, k] - (self.A @ xs[k] + self.B @ us[k])):
                row(e, 0.0, 0.0)
        off = 0
        for k in range(1, N + 1):
            for i in range(nx):
                if hard:
                    if np.isfinite(self.x_lo[i]) or np.isfinite(self.x_hi[i]):
                        row(xs[k][i], self.x_lo[i], self.x_hi[i])
                else:
                    if np.isfinite(self.x_hi[i]):
                        row(xs[k][i] - S[off + k - 1], -np.inf, self.x_hi[i])
                    if np.isfinite(self.x_lo[i]):
                        row(xs[k][i] + S[off + k - 1], self.x_lo[i], np.inf)
        off += n_sb
        for k in range(N if len(self.h) else 0):
            z = ca.vertcat(xs[k], us[k])
            for j in range(len(self.h)):
                e = ca.mtimes(self.H[j:j + 1, :], z)
                row(e if hard else e - S[off + k], -np.inf, self.h[j])
        off += n_sg
        xn = xs[N]
        for i in range(len(self.g)):
            e = ca.mtimes(self.Gx[i:i + 1, :], xn) + ca.mtimes(self.Gt[i:i + 1, :], TH)
            if hard:
                row(e, self.g[i] if self.term_eq else -np.inf, self.g[i])
            else:
                row(e - S[off + i], -np.inf, self.g[i])
                if self.term_eq:
                    row(e + S[off + i], self.g[i], np.inf)
        if not hard:
            J = J + self.rho * ca.sum1(S) if S.numel() else J
        # λZ_s
        for M, lo, hi in ((self.Mx, self.x_lo, self.x_hi), (self.Mu, self.u_lo, self.u_hi)):
            for i in range(M.shape[0]):
                if np.abs(M[i]).max() <= 1e-14 or not (np.isfinite(lo[i]) or np.isfinite(hi[i])):
                    continue
                row(ca.mtimes(M[i:i + 1, :], TH), self.lam * lo[i], self.lam * hi[i])
        if len(self.h):
            HM = self.H @ np.vstack([self.Mx, self.Mu])
            for j in range(len(self.h)):
                row(ca.mtimes(HM[j:j + 1, :], TH), -np.inf, self.lam * self.h[j])
        w = ca.vertcat(ca.vec(U), ca.vec(X), TH, S)
        self.nw = w.numel()
        self.lbx = np.concatenate([np.tile(self.u_lo, N), np.full(nx * N + nth, -np.inf),
                                   np.zeros(S.numel())])
        self.ubx = np.concatenate([np.tile(self.u_hi, N), np.full(nx * N + nth + S.numel(), np.inf)])
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)
        nlp = {"x": w, "p": ca.vertcat(X0, YT, OB), "f": J, "g": ca.vertcat(*gs)}
        opts = {"print_time": False, "record_time": True, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.max_wall_time": max_wall}
        self.solver = ca.nlpsol("p_n_o", "ipopt", nlp, opts)
        self.n_sb, self.n_sg, self.n_st = n_sb, n_sg, n_st

        # ---- V_N exactly as Problem::cost: single shooting from x̂, exact maxima
        Ue = ca.SX.sym("ue", nu, N)
        xe = [X0]
        for k in range(N):
            xe.append(self.A @ xe[k] + self.B @ Ue[:, k])
        ue = [Ue[:, k] for k in range(N)]
        parts = self.cost_parts(xe, ue, TH, YT, OB)
        soft = 0
        for k in range(N + 1):
            v = [xe[k][i] - self.x_hi[i] for i in range(nx) if np.isfinite(self.x_hi[i])]
            v += [self.x_lo[i] - xe[k][i] for i in range(nx) if np.isfinite(self.x_lo[i])]
            soft += ca.fmax(0, ca.mmax(ca.vertcat(*v))) if v else 0
            if k < N and len(self.h):
                r = self.H @ ca.vertcat(xe[k], ue[k]) - self.h
                soft += ca.fmax(0, ca.mmax(r))
        if len(self.g):
            r = self.Gx @ xe[N] + self.Gt @ TH - self.g
            soft += ca.sum1(ca.fabs(r)) if self.term_eq else ca.sum1(ca.fmax(0, r))
        self.vn_fun = ca.Function("vn", [Ue, TH, X0, YT, OB],
                                  [parts[0], parts[1], parts[2], self.rho * soft, soft,
                                   ca.horzcat(*xe)])

    # ---- the cost (11) without the soft terms
    def cost_parts(self, xs, us, th, yt, ob):
        ca, np = self.ca, self.np
        N = self.N
        xa, ua = self.Mx @ th, self.Mu @ th
        quad = lambda v, M: ca.dot(v, M @ v)
        stage = 0
        for k in range(N):
            stage += quad(xs[k] - xa, self.Q) + quad(us[k] - ua, self.R)
        if np.abs(self.P).max() > 0:
            stage += quad(xs[N] - xa, self.P)
        ea = self.y_eq + self.My @ th - yt
        offset = quad(ea, self.kappa)
        o = self.outs
        pts = []
        for p in range(N + 1):
            u = us[p] if p < N else ua
            y = self.y_eq[o] + self.C[o, :] @ xs[p] + self.D[o, :] @ u
            pts.append(y)
        pts.append(self.y_eq[o] + self.My[o, :] @ th)
        avoid = 0
        for y in pts:
            avoid += self.penalty(y, ob)
        return stage, offset, avoid

    def smooth_cost(self, xs, us, th, yt, ob):
        s, o, a = self.cost_parts(xs, us, th, yt, ob)
        return s + o + a

    def pow_eps(self, v):
        m = self.ca.fmax(0, v)
        return m * m if self.eps == 2 else m

    def penalty(self, y, ob):
        """sum_i mu_i F(y, O_i) over the static regions and the sensed slots."""
        ca, np = self.ca, self.np
        d = self.dd
        tot = 0
        for reg in self.pr["static_regions"]:
            mu = reg["mu"]
            if reg["kind"] == "in":
                c = np.array(reg["c"])
                prod = 1
                for E in reg["es"]:
                    v = y - c
                    prod = prod * ca.fmax(0, ca.dot(v, np.array(E) @ v) - 1 + reg["margin"])
                tot += mu * (prod * prod if self.eps == 2 else prod)
            else:
                tot += mu * self.pow_eps(self.keep_out_g(y, reg["region"]))
        mu = self.pr["sensed_mu"]
        for sl in range(self.n_slots):
            b = sl * (d + 2)
            v = y - ob[b:b + d]
            tot += mu * ob[b + d + 1] * self.pow_eps(ob[b + d] - ca.dot(v, v))
        return tot

    def keep_out_g(self, y, r):
        np, ca = self.np, self.ca
        c = np.array(r["c"])
        if r["type"] == "sphere":
            v = y - c
            return r["r"] ** 2 - ca.dot(v, v)
        if r["type"] == "ellipsoid":
            v = y - c
            return 1 - ca.dot(v, np.array(r["e"]) @ v)
        raise NotImplementedError("box regions are not modelled in this script")

    # ---- numeric helpers
    def params(self, st):
        np = self.np
        x0 = np.array(st["x"]) - np.array(self.pr["x_eq"])
        ob = np.zeros((self.dd + 2) * self.n_slots)
        for i, o in enumerate(st["obstacles"]):
            if o["type"] != "sphere":
                raise NotImplementedError("only sensed spheres are modelled in this script")
            b = i * (self.dd + 2)
            ob[b:b + self.dd] = o["c"]
            ob[b + self.dd] = o["r"] ** 2
            ob[b + self.dd + 1] = 1.0
        return x0, np.array(st["target"], dtype=float), ob

    def vn(self, u, th, x0, yt, ob):
        """(V_N, parts, soft violation) of a plan (deviation u, N·nu row-major), or inf if a
        hard constraint is violated (tolerance as Problem::cost)."""
        np = self.np
        u = np.asarray(u, dtype=float).reshape(self.N, self.nu)
        th = np.asarray(th, dtype=float)
        tol = lambda b: 1e-6 * (1 + np.abs(b))
        fin = lambda b: np.where(np.isfinite(b), b, 0.0)
        xa, ua = self.Mx @ th, self.Mu @ th
        lam = self.lam
        bad = (np.any((xa > lam * self.x_hi + tol(fin(self.x_hi))))
               or np.any(xa < lam * self.x_lo - tol(fin(self.x_lo)))
               or np.any(ua > lam * self.u_hi + tol(fin(self.u_hi)))
               or np.any(ua < lam * self.u_lo - tol(fin(self.u_lo)))
               or np.any(u > self.u_hi + tol(fin(self.u_hi)))
               or np.any(u < self.u_lo - tol(fin(self.u_lo))))
        st, of, av, so, viol, _ = self.vn_fun(u.T, th, x0, yt, ob)
        parts = dict(stage=float(st), offset=float(of), avoid=float(av), soft=float(so))
        total = np.inf if bad else sum(parts.values())
        return total, parts, float(viol)

    def initial_guess(self, x0):
        """Cold guess: u = u_eq, theta = 0, states simulated."""
        np = self.np
        N, nu = self.N, self.nu
        x, xs = x0, []
        for _ in range(N):
            x = self.A @ x
            xs.append(x)
        return np.concatenate([np.zeros(nu * N), np.concatenate(xs), np.zeros(self.nth),
                               np.zeros(self.n_sb + self.n_sg + self.n_st)])

    def shift(self, w):
        """The solution w shifted by one stage (last stage repeated), theta kept."""
        N, nx, nu = self.N, self.nx, self.nu
        w = w.copy()
        for o, n, m in ((0, N, nu), (nu * N, N, nx)):  # U and X: views into w
            v = w[o:o + n * m].reshape(n, m)
            v[:-1] = v[1:].copy()
        o = nu * N + nx * N + self.nth
        for n in (self.n_sb, self.n_sg):
            if n:
                s = w[o:o + n]
                s[:-1] = s[1:].copy()
                o += n
        return w

    def split(self, w):
        N, nx, nu = self.N, self.nx, self.nu
        o = nu * N + nx * N
        return w[:nu * N], w[o:o + self.nth]


def pct(v, q):
    import numpy as np
    return float(np.percentile(np.asarray(v, dtype=float), q)) if len(v) else float("nan")


def compare(path, hard, warm, max_wall, limit):
    import numpy as np

    doc = json.loads(pathlib.Path(path).read_text())
    pr, steps = doc["problem"], doc["steps"][:limit] if limit else doc["steps"]
    n_slots = max([len(s["obstacles"]) for s in steps] + [0])
    t0 = time.perf_counter()
    nlp = Nlp(pr, n_slots, hard, max_wall)
    t_build = time.perf_counter() - t0
    w = None
    rows = []
    for st in steps:
        x0, yt, ob = nlp.params(st)
        if w is None:
            w0 = nlp.initial_guess(x0)
        else:
            w0 = nlp.shift(w) if warm == "shift" else w
        t = time.perf_counter()
        sol = nlp.solver(x0=w0, p=np.concatenate([x0, yt, ob]), lbx=nlp.lbx, ubx=nlp.ubx,
                         lbg=nlp.lbg, ubg=nlp.ubg)
        dt = time.perf_counter() - t
        stats = nlp.solver.stats()
        w = np.array(sol["x"]).ravel()
        u, th = nlp.split(w)
        v_ip, parts_ip, viol_ip = nlp.vn(u, th, x0, yt, ob)
        v_us, parts_us, viol_us = nlp.vn(st["plan_u"], st["plan_theta"], x0, yt, ob)
        rows.append(dict(
            k=st["k"], ours_us=st["time_us"], ip_us=dt * 1e6,
            ip_wall_us=stats.get("t_wall_total", float("nan")) * 1e6,
            ip_iter=stats.get("iter_count", -1), ok=bool(stats.get("success", False)),
            ip_status=stats.get("return_status", "?"), v_ours=st["cost"], v_ours_py=v_us,
            v_ip=v_ip, parts_ip=parts_ip, parts_us=parts_us, viol_ip=viol_ip,
            viol_us=viol_us, nobs=len(st["obstacles"]), status=st["status"],
            qp_iters=st["qp_iters"], sqp_iters=st["sqp_iters"]))
    name = pathlib.Path(doc["scenario"]).stem + (" hard" if hard else " soft")
    return dict(name=name, pr=pr, rows=rows, build_s=t_build)


def rel_diff(rows):
    """(V_ipopt - V_ours) / max(|V_ours|, 1e-6 max_k |V_ours|) at the steps IPOPT solved
    (near the set point both costs are at the solvers' tolerance, ~1e-7 absolute, and a plain
    ratio means nothing); NaN where IPOPT failed."""
    import numpy as np

    floor = 1e-6 * max(abs(x["v_ours"]) for x in rows)
    return np.array([(x["v_ip"] - x["v_ours"]) / max(abs(x["v_ours"]), floor) if x["ok"]
                     else np.nan for x in rows])


def table(results):
    import numpy as np

    hdr = ("| scenario, IPOPT variant | steps | ours p50 / p90 / p99 / max µs | IPOPT p50 / p90 / p99 / max µs "
           "| ratio p50 / p99 | IPOPT t_wall_total p50 / p99 µs | ΔV_N rel median / min / max "
           "| IPOPT failures | V_N check |")
    print(hdr)
    print("|" + "---|" * 9)
    for r in results:
        rows = r["rows"]
        o = [x["ours_us"] for x in rows]
        i = [x["ip_us"] for x in rows]
        iw = [x["ip_wall_us"] for x in rows]
        rel = rel_diff(rows)
        floor = 1e-6 * max(abs(x["v_ours"]) for x in rows)
        chk = max(abs(x["v_ours_py"] - x["v_ours"]) / max(abs(x["v_ours"]), floor) for x in rows)
        fails = sum(not x["ok"] for x in rows)
        q = lambda v: " / ".join(f"{pct(v, p):.0f}" for p in (50, 90, 99)) + f" / {max(v):.0f}"
        print(f"| {r['name']} | {len(rows)} | {q(o)} | {q(i)} "
              f"| {pct(i, 50) / pct(o, 50):.1f} / {pct(i, 99) / pct(o, 99):.1f} "
              f"| {pct(iw, 50):.0f} / {pct(iw, 99):.0f} "
              f"| {np.nanmedian(rel):+.2e} / {np.nanmin(rel):+.2e} / {np.nanmax(rel):+.2e} "
              f"| {fails} | {chk:.1e} |")


def details(r):
    import numpy as np

    rows = r["rows"]
    st = {}
    for x in rows:
        st[x["ip_status"]] = st.get(x["ip_status"], 0) + 1
    it = [x["ip_iter"] for x in rows]
    qi = [x["qp_iters"] for x in rows]
    sq = [x["sqp_iters"] for x in rows]
    rel = rel_diff(rows)
    print(f"\n{r['name']}: NLP build {r['build_s']:.2f} s; IPOPT statuses {st}; IPOPT iterations "
          f"median {np.median(it):.0f} max {max(it)}; ours: SQP iterations median "
          f"{np.median(sq):.0f} max {max(sq)}, IPM iterations median {np.median(qi):.0f} max "
          f"{max(qi)}; steps with obstacles {sum(x['nobs'] > 0 for x in rows)}; "
          f"|ΔV_N| > 1e-3 rel at {int((np.abs(np.nan_to_num(rel)) > 1e-3).sum())} steps; "
          f"IPOPT failed at steps {[x['k'] for x in rows if not x['ok']]}")
    for j in np.argsort(-np.nan_to_num(np.abs(rel), nan=-1.0))[:3]:
        x = rows[j]
        f = lambda p: ", ".join(f"{k} {v:.6g}" for k, v in p.items())
        print(f"  step {x['k']}: V ours {x['v_ours']:.8g} ({f(x['parts_us'])}; soft violation "
              f"{x['viol_us']:.3g}) | V IPOPT {x['v_ip']:.8g} ({f(x['parts_ip'])}; soft violation "
              f"{x['viol_ip']:.3g}) | ours {x['status']}, IPOPT {x['ip_status']}")


def main():
    ensure_venv()
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenarios", nargs="*", help="scenario TOML files (exported first)")
    ap.add_argument("--json", nargs="*", default=[], help="already exported JSON files")
    ap.add_argument("--steps", type=int, help="closed-loop steps to export (default: the example's 300)")
    ap.add_argument("--limit", type=int, help="solve only the first LIMIT exported steps")
    ap.add_argument("--variants", default="soft,hard",
                    help="comma list: soft (our objective, default) and/or hard (state bounds, "
                         "general rows and terminal rows as hard constraints, eq. 15 literally)")
    ap.add_argument("--warm", choices=["shift", "prev"], default="shift")
    ap.add_argument("--max-wall", type=float, default=5.0, help="IPOPT max_wall_time per solve, s")
    a = ap.parse_args()
    if not a.scenarios and not a.json:
        ap.error("give scenario TOML files or --json files")
    paths = [export(s, a.steps) for s in a.scenarios] + [pathlib.Path(p) for p in a.json]
    variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    if not variants or any(v not in ("soft", "hard") for v in variants):
        ap.error("--variants takes soft and/or hard")
    results = []
    for p in paths:
        for v in variants:
            print(f"solving {p} with IPOPT ({v}) ...", file=sys.stderr)
            results.append(compare(p, v == "hard", a.warm, a.max_wall, a.limit))
    print()
    table(results)
    for r in results:
        details(r)


if __name__ == "__main__":
    main()
