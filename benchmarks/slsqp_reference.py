"""The paper's fit, one problem at a time: SciPy SLSQP on eq. (4) under (5)-(9).

A faithful re-implementation of section II-E for the benchmarks. It shares the model
definitions with the package (configurations, padded design rows, aorta windows, initial
guesses) but none of its solver or kinematics code:

* unknowns as in the paper: the quaternion ``z`` (4 numbers), and ``R_k`` and ``eta_k`` per
  actuator, with each actuator twisting the frame by ``eta_k`` about u before bending in the
  (u, v) plane with radius ``R_k``;
* objective: eq. (4) with eq. (3) point-to-point distances, in numpy;
* constraints: (5) ``|z| = 1`` as an equality, (6) as an inequality, (7)-(9) as bounds
  (``R_k <= R_MAX`` stands in for a straight actuator, which this parameterisation cannot
  reach);
* SciPy's SLSQP with its default finite-difference gradients, ``maxiter=100``.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from jaxcath.polyline import arc_length

R_MAX = 1e4  # mm: "straight" in the (R, eta) parameterisation


def quat_matrix(z: np.ndarray) -> np.ndarray:
    """T(z) for a (near-)unit quaternion (scalar first), as the paper's eq. (5) assumes."""
    w, x, y, zz = z
    return np.array(
        [
            [1 - 2 * (y * y + zz * zz), 2 * (x * y - w * zz), 2 * (x * zz + w * y)],
            [2 * (x * y + w * zz), 1 - 2 * (x * x + zz * zz), 2 * (y * zz - w * x)],
            [2 * (x * zz - w * y), 2 * (y * zz + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def catheter_points(z, radii, etas, part_length, part_actuator, sample_part, sample_s, origin):
    """Catheter centre line (S, 3) in the paper's convention (frames twisted by eta)."""
    F = quat_matrix(z)  # columns u, v, n
    t = np.asarray(origin, float).copy()
    starts = []
    for i, L in enumerate(part_length):
        k = part_actuator[i]
        if k >= 0:
            c, s = np.cos(etas[k]), np.sin(etas[k])
            u, v, n = F[:, 0], F[:, 1], F[:, 2]
            F = np.stack([u, c * v + s * n, -s * v + c * n], axis=1)  # rotate v about u by eta
        starts.append((F.copy(), t.copy(), radii[k] if k >= 0 else np.inf))
        Rk = radii[k] if k >= 0 else np.inf
        u, v = F[:, 0], F[:, 1]
        if np.isfinite(Rk):
            th = L / Rk
            t = t + Rk * np.sin(th) * u + Rk * (1 - np.cos(th)) * v
            F = np.stack([np.cos(th) * u + np.sin(th) * v, -np.sin(th) * u + np.cos(th) * v, F[:, 2]], axis=1)
        else:
            t = t + L * u
    out = np.empty((len(sample_part), 3))
    for m, (pi, s) in enumerate(zip(sample_part, sample_s)):
        Fi, ti, Ri = starts[pi]
        u, v = Fi[:, 0], Fi[:, 1]
        if np.isfinite(Ri):
            out[m] = ti + Ri * np.sin(s / Ri) * u + Ri * (1 - np.cos(s / Ri)) * v
        else:
            out[m] = ti + s * u
    return out


def objective(p: np.ndarray, q: np.ndarray) -> float:
    """Eq. (4), point-to-point as written."""
    d2 = np.sum((p[:, None, :] - q[None, :, :]) ** 2, axis=-1)
    return 0.5 * (d2.min(axis=1).mean() + d2.min(axis=0).mean())


def w_to_paper(w: np.ndarray, n_act: int) -> tuple[np.ndarray, np.ndarray]:
    """Bending vectors (K, 2) of the package to the paper's (R, eta) of the real actuators."""
    w = np.asarray(w, float)[:n_act]
    kappa = np.hypot(w[:, 0], w[:, 1])
    psi = np.arctan2(w[:, 1], w[:, 0])
    eta = np.angle(np.exp(1j * (psi - np.r_[0.0, psi[:-1]])))
    radius = np.where(kappa > 1.0 / R_MAX, 1.0 / np.maximum(kappa, 1e-300), R_MAX)
    return radius, eta


class Problem:
    """One (configuration, position) problem, from a DesignBatch row and an aorta centre line."""

    def __init__(self, batch, ci: int, centerline: np.ndarray, j: int):
        m = batch.sample_mask[ci]
        self.sample_part = batch.sample_part[ci][m]
        self.sample_s = batch.sample_s[ci][m]
        self.part_length = batch.part_length[ci][batch.part_mask[ci]]
        self.part_actuator = batch.part_actuator[ci][batch.part_mask[ci]]
        self.n_act = int(batch.actuator_mask[ci].sum())
        self.r_min = 1.0 / batch.kappa_max[ci][: self.n_act]
        s = arc_length(centerline)
        sel = (s - s[j] >= -1e-9) & (s - s[j] <= batch.length[ci] + 1e-3)
        self.window = centerline[sel]
        self.origin = centerline[j]
        d = centerline[j + 1] - centerline[j]
        self.direction = d / np.linalg.norm(d)

    def points(self, x: np.ndarray) -> np.ndarray:
        K = self.n_act
        return catheter_points(
            x[:4],
            x[4 : 4 + 2 * K : 2],
            x[5 : 5 + 2 * K : 2],
            self.part_length,
            self.part_actuator,
            self.sample_part,
            self.sample_s,
            self.origin,
        )

    def F(self, x: np.ndarray) -> float:
        return objective(self.points(x), self.window)

    def solve(self, z0: np.ndarray, w0: np.ndarray, maxiter: int = 100):
        """SLSQP from one initial guess (package quaternion and bending vectors)."""
        radius, eta = w_to_paper(w0, self.n_act)
        radius = np.clip(radius, self.r_min, R_MAX)
        x0 = np.concatenate([z0, np.stack([radius, eta], axis=1).ravel()])
        bounds = [(-1, 1)] * 4
        for k in range(self.n_act):
            bounds += [(self.r_min[k], R_MAX), (-np.pi, np.pi)]
        cons = [
            {"type": "eq", "fun": lambda x: np.dot(x[:4], x[:4]) - 1.0},
            {"type": "ineq", "fun": lambda x: quat_matrix(x[:4])[:, 0] @ self.direction},
        ]
        res = minimize(self.F, x0, method="SLSQP", bounds=bounds, constraints=cons, options={"maxiter": maxiter})
        return res.x, float(res.fun), res
