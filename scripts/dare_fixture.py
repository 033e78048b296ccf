#!/usr/bin/env python3
"""Independent reference for the controller's offline design.

Builds the paper's ball-on-plate linearisation at the origin (eq. 27, k = m/(m + I_b/r^2)),
discretises it by zero-order hold with scipy.linalg.expm (Ts = 0.25 s), solves the DARE with
scipy.linalg.solve_discrete_are and writes A, B, P, K (u = K x) to
controller/tests/fixtures/ball_plate_lqr.json.  Requires numpy + scipy (not needed by CI:
the JSON is committed).
"""
import json, pathlib
import numpy as np
from scipy.linalg import expm, solve_discrete_are

m, r, ib, g, ts = 0.05, 0.01, 2.5e-6, 9.81, 0.25
k = m / (m + ib / r**2)
ac = np.zeros((8, 8)); bc = np.zeros((8, 2))
ac[0, 4] = ac[1, 5] = ac[2, 6] = ac[3, 7] = 1.0
ac[4, 2] = ac[5, 3] = k * g
bc[6, 0] = bc[7, 1] = 1.0
M = np.zeros((10, 10)); M[:8, :8] = ac * ts; M[:8, 8:] = bc * ts
E = expm(M); A = E[:8, :8]; B = E[:8, 8:]
Q = np.diag([2, 2, 1, 1, 10, 10, 50, 50.0]); R = np.diag([0.01, 0.01])
P = solve_discrete_are(A, B, Q, R)
K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
res = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) - P
out = {"source": "scipy %s solve_discrete_are + expm" % __import__("scipy").__version__,
       "ts": ts, "A": A.tolist(), "B": B.tolist(), "P": P.tolist(), "K": K.tolist(),
       "residual_fro": float(np.linalg.norm(res))}
p = pathlib.Path(__file__).resolve().parent.parent / "controller/tests/fixtures/ball_plate_lqr.json"
p.write_text(json.dumps(out, indent=1))
print("wrote", p, "residual", out["residual_fro"])
