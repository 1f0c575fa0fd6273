"""PyElastica side of ``benchmarks/mechanics_vs_pyelastica.py`` (runs in its own venv).

Reads a JSON list of cases on stdin, simulates each with PyElastica's Cosserat rod by damped
dynamics until it is at rest, and prints one JSON object per case on stdout. Units: SI inside
PyElastica; the cases and the results are in mm and N, as jaxcath's.

Cases
-----
``{"kind": "cantilever", "length_mm", "EI_Nmm2", "radius_mm", "elements", "tip_force_N": [fx, fy, fz]}``:
clamped at the origin along +x (PyElastica's ``OneEndFixedBC`` on node 0 and element 0, that
element straddling the origin as jaxcath's clamped edge does), a dead load at the tip
(``EndpointForces``, ramped up at the start).

``{"kind": "torus", ..., "R_mm", "a_mm", "penalty_N_per_mm"}``: a rod straight at rest,
placed along the centre circle of a torus (centre-line radius R, lumen radius a, around the z
axis) from (R, 0, 0) along +y, clamped there; the wall is a penalty force on every node,
``k max(0, d + r - a)`` towards the centre circle (PyElastica has no contact with a vessel
surface; this is the user-defined force its documentation describes).
"""

from __future__ import annotations

import json
import sys
import time

import elastica as ea
import numpy as np

DENSITY = 6450.0  # kg/m^3, nitinol: only the dynamics to rest depend on it


class TorusWall(ea.NoForces):
    """Penalty wall of a torus around the z axis, on every node (SI)."""

    def __init__(self, R, a, k, r):
        super().__init__()
        self.R, self.a, self.k, self.r = R, a, k, r

    def apply_forces(self, system, time=0.0):
        x = system.position_collection
        rho = np.hypot(x[0], x[1])
        c = np.stack([self.R * x[0] / rho, self.R * x[1] / rho, np.zeros_like(rho)])
        d = x - c
        dist = np.linalg.norm(d, axis=0)
        pen = np.maximum(dist + self.r - self.a, 0.0)
        system.external_forces[:] -= self.k * pen * d / np.maximum(dist, 1e-12)


class Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
    pass


def run_case(case: dict) -> dict:
    L = case["length_mm"] * 1e-3
    r = case["radius_mm"] * 1e-3
    EI = case["EI_Nmm2"] * 1e-6  # N m^2
    n = int(case["elements"])
    A = np.pi * r * r
    I = A * A / (4 * np.pi)
    E = EI / I
    G = E / (2 * 1.3)  # nu = 0.3, as jaxcath's default GJ = EI / 1.3
    omega = 3.516 * np.sqrt(EI / (DENSITY * A * L**4))  # first bending mode, rad/s
    # node 0 half an element behind the base and the rod L + dx / 2 long, so that its clamped
    # first element straddles the base as jaxcath's clamped edge does (dx = L / (n - 1/2), the
    # same edge length); the tip, node n, is at arc length L from the base
    dx = L / (n - 0.5)
    dt = 0.3 * dx / np.sqrt(E / DENSITY)  # below the axial waves' limit
    sim = Sim()
    if case["kind"] == "cantilever":
        rod = ea.CosseratRod.straight_rod(
            n,
            np.array([-dx / 2, 0.0, 0.0]),
            np.array([1.0, 0.0, 0.0]),
            np.array([0.0, 1.0, 0.0]),
            L + dx / 2,
            r,
            DENSITY,
            youngs_modulus=E,
            shear_modulus=G,
        )
        sim.append(rod)
        force = np.asarray(case["tip_force_N"], float)
        ramp = 5.0 / omega
        sim.add_forcing_to(rod).using(ea.EndpointForces, 0.0 * force, force, ramp_up_time=ramp)
    else:
        R, a = case["R_mm"] * 1e-3, case["a_mm"] * 1e-3
        # on the centre circle, the clamped first element straddling the base (R, 0, 0) along
        # the circle's tangent +y, as jaxcath's clamped edge (not along the circle's first chord)
        phi = (np.arange(n + 1) - 0.5) * dx / R
        pos = np.stack([R * np.cos(phi), R * np.sin(phi), np.zeros_like(phi)])
        pos[:, 0] = [R, -dx / 2, 0.0]
        pos[:, 1] = [R, dx / 2, 0.0]
        rod = ea.CosseratRod.straight_rod(
            n,
            pos[:, 0],
            np.array([0.0, 1.0, 0.0]),
            np.array([0.0, 0.0, 1.0]),
            float(np.sum(np.linalg.norm(np.diff(pos, axis=1), axis=0))),
            r,
            DENSITY,
            youngs_modulus=E,
            shear_modulus=G,
            position=pos,
        )
        sim.append(rod)
        k = case["penalty_N_per_mm"] * 1e3
        sim.add_forcing_to(rod).using(TorusWall, R, a, k, r)
        ramp = 0.0
    sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
    sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=2.0 * omega, time_step=dt)
    sim.finalize()
    stepper = ea.PositionVerlet()
    t, steps, chunk = 0.0, 0, 2000
    t0 = time.perf_counter()
    v_tol = 1e-7 * L * omega  # at rest: node speeds below 1e-7 L per 1/omega
    at_rest = False
    while steps < int(case.get("max_steps", 3_000_000)):
        for _ in range(chunk):
            t = stepper.step(sim, t, dt)
        steps += chunk
        if t > ramp and np.max(np.linalg.norm(rod.velocity_collection, axis=0)) < v_tol:
            at_rest = True
            break
    wall = time.perf_counter() - t0
    x = rod.position_collection * 1e3  # mm
    out = {"tip_mm": x[:, -1].tolist(), "steps": steps, "time_s": wall, "sim_time_s": t, "at_rest": at_rest}
    if case["kind"] == "torus":
        R, a, rr = case["R_mm"], case["a_mm"], case["radius_mm"]
        rho = np.hypot(x[0], x[1])
        dist = np.hypot(rho - R, x[2])
        pen = np.maximum(dist + rr - a, 0.0)
        out["wall_force_N"] = float(np.sum(case["penalty_N_per_mm"] * pen))
        out["max_penetration_mm"] = float(pen.max())
    return out


def main() -> int:
    cases = json.load(sys.stdin)
    for case in cases:
        print(json.dumps(run_case(case)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
