"""Benchmark: jaxcath's static rod against PyElastica 1.0's damped dynamics, side by side (issue 25).

    .venv/bin/python benchmarks/mechanics_vs_pyelastica.py [--elements 50] [--quick]

Cases (mm, N; a nitinol-like wire: L = 100 mm, r = 0.5 mm, EI = 1000 N mm^2):

1. **Cantilever under a dead tip load**, alpha = P L^2 / EI in {1, 5, 10}: each code's tip against
   the elastica (Bisshopp & Drucker 1945, solved here by shooting to 1e-10), as a fraction of L.
   Both clamps hold a first edge that straddles the base (PyElastica's node 0 and element 0, the
   rod placed half an element behind the base), so both rods are L long from the base.
   jaxcath: one static solve (``mechanics.newton.solve_rods``, load steps); PyElastica: its
   Cosserat rod, clamped, the load ramped up, analytically damped until every node is at rest.
2. **A straight rod in a torus** (centre-line radius 30 mm, lumen radius 4 mm, a quarter turn
   long): jaxcath pushes it in (``mechanics.contact.insert``, the wall as the C2 spline of the
   torus's signed distance, augmented-Lagrangian contact); PyElastica starts it on the centre
   circle and lets it spring out against a penalty wall (it has no contact with a vessel
   surface; the penalty is a user-defined force). Tip positions, total wall force and
   penetration side by side.
3. **A batch**: 256 cantilevers with loads spread over alpha in [0.5, 10] in one jaxcath call
   (``vmap``), time per rod, against PyElastica's time per rod.

PyElastica runs in its own environment, ``benchmarks/.pyelastica-venv`` (created on first use
with ``pip install pyelastica==1.0.0``; its numba pins numpy apart from ours), through
``benchmarks/pyelastica_worker.py``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np
from _common import ROOT, print_header, timed
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

VENV = ROOT / "benchmarks" / ".pyelastica-venv"
WORKER = ROOT / "benchmarks" / "pyelastica_worker.py"
L_MM, EI, R_WIRE = 100.0, 1000.0, 0.5
TORUS = {"R_mm": 30.0, "a_mm": 4.0}


def elastica_tip(alpha: float) -> tuple[float, float]:
    """Tip (x, y) / L of a clamped cantilever along +x under a dead load alpha EI / L^2 along +y.

    The tangent angle obeys ``theta'' = -alpha cos(theta)`` (s in [0, 1]), ``theta(0) = 0``,
    ``theta'(1) = 0``: shoot on ``theta'(0)`` (in (0, alpha]) with a tight ODE solve.
    """

    def shoot(k0: float):
        f = lambda s, u: [u[1], -alpha * np.cos(u[0]), np.cos(u[0]), np.sin(u[0])]
        sol = solve_ivp(f, (0.0, 1.0), [0.0, k0, 0.0, 0.0], rtol=1e-12, atol=1e-13)
        return sol.y[:, -1]

    k0 = brentq(lambda k: shoot(k)[1], 1e-9, alpha, xtol=1e-14)
    end = shoot(k0)
    return float(end[2]), float(end[3])


def pyelastica_python() -> str | None:
    py = VENV / "bin" / "python"
    ok = lambda: subprocess.run([str(py), "-c", "import elastica"], capture_output=True).returncode == 0
    if py.exists() and ok():
        return str(py)
    print(f"creating {VENV.relative_to(ROOT)} (pip install pyelastica==1.0.0) ...", flush=True)
    subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True, capture_output=True)
    p = subprocess.run([str(py), "-m", "pip", "install", "-q", "pyelastica==1.0.0"], capture_output=True, text=True)
    if p.returncode != 0 or not ok():
        print(f"PyElastica could not be installed: {p.stderr.strip().splitlines()[-1:]}; its column is left out")
        return None
    return str(py)


def run_pyelastica(py: str, cases: list[dict]) -> list[dict]:
    p = subprocess.run([py, str(WORKER)], input=json.dumps(cases), capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        sys.exit(f"the PyElastica worker failed:\n{p.stderr[-2000:]}")
    return [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--elements", type=int, default=50, help="edges (jaxcath) and elements (PyElastica)")
    ap.add_argument("--quick", action="store_true", help="alpha = 1 only, no batch")
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxcath import runtime
    from jaxcath.fields.sdf import SdfGrid
    from jaxcath.mechanics.contact import ContactOptions, insert, wall_from_grid
    from jaxcath.mechanics.newton import ROD_STATUS_NAMES, load_steps, solve_rods
    from jaxcath.mechanics.rod import uniform_rod

    runtime.setup()
    print_header()
    alphas = [1.0] if args.quick else [1.0, 5.0, 10.0]
    n = args.elements
    py = pyelastica_python()

    # 1. cantilevers
    cases = [
        {
            "kind": "cantilever",
            "length_mm": L_MM,
            "EI_Nmm2": EI,
            "radius_mm": R_WIRE,
            "elements": n,
            "tip_force_N": [0.0, a * EI / L_MM**2, 0.0],
        }
        for a in alphas
    ]
    pe = run_pyelastica(py, cases) if py else [None] * len(cases)
    print(f"\n1. cantilever, dead tip load, {n} edges / elements; tip error against the elastica, % of L")
    print(
        f"{'alpha':>6} {'elastica x, y / L':>20} {'jaxcath err':>12} {'time (1st, warm)':>18} "
        f"{'PyElastica err':>15} {'time':>8} {'steps':>9}"
    )
    for a, res in zip(alphas, pe):
        shape, p = uniform_rod(n + 1, L_MM, EI, radius_mm=R_WIRE, tip_force=(0.0, a * EI / L_MM**2, 0.0))
        fr = load_steps(p)
        one = jax.tree_util.tree_map(lambda v: v[None], p)
        with timed() as t1:
            sol = jax.block_until_ready(solve_rods(shape, one, fractions=fr))
        with timed() as t2:
            sol = jax.block_until_ready(solve_rods(shape, one, fractions=fr))
        ex, ey = elastica_tip(a)
        tip = np.asarray(sol.x[0, -1]) / L_MM
        err = 100 * np.hypot(tip[0] - ex, tip[1] - ey)
        status = ROD_STATUS_NAMES[int(sol.status[0])]
        pe_txt = "-" * 15 + f" {'-':>8} {'-':>9}"
        if res is not None:
            ptip = np.asarray(res["tip_mm"]) / L_MM
            perr = 100 * np.hypot(ptip[0] - ex, ptip[1] - ey)
            pe_txt = f"{perr:>14.3f}% {res['time_s']:>7.1f}s {res['steps']:>9,}" + (
                "" if res["at_rest"] else " (not at rest)"
            )
        print(
            f"{a:>6.1f} {ex:>9.5f}, {ey:.5f} {err:>11.4f}% {t1.s:>8.2f}s, {t2.s * 1e3:>5.0f} ms "
            f"{pe_txt}  [{status}, {int(sol.iterations[0])} Newton its]"
        )

    # 2. a straight rod in a torus
    R, a_t = TORUS["R_mm"], TORUS["a_mm"]
    length = R * np.pi / 2
    spacing = 0.5
    lo = np.array([-8.0, -10.0, -8.0])
    hi = np.array([R + 10.0, R + 10.0, 8.0])
    m = np.ceil((hi - lo) / spacing).astype(int) + 1
    x, y, z = np.meshgrid(*[lo[k] + spacing * np.arange(m[k]) for k in range(3)], indexing="ij")
    grid = SdfGrid(lo, spacing, np.sqrt((np.hypot(x, y) - R) ** 2 + z * z) - a_t, 100.0)
    wall = wall_from_grid(grid, jnp.float64)
    shape, p = uniform_rod(
        n + 1,
        length,
        EI,
        radius_mm=R_WIRE,
        base_position=(R, 0.0, 0.0),
        base_tangent=(0.0, 1.0, 0.0),
        base_normal=(-1.0, 0.0, 0.0),
    )
    run = jax.jit(lambda p, w: insert(shape, p, w, jnp.linspace(0.1, 1.0, 10), contact=ContactOptions()))
    with timed() as t1:
        sols = jax.block_until_ready(run(p, wall))
    with timed() as t2:
        sols = jax.block_until_ready(run(p, wall))
    last = jax.tree_util.tree_map(lambda v: v[-1], sols)
    jtip = np.asarray(last.rod.x[-1])
    jforce = float(np.sum(np.asarray(last.force)))
    jpen = max(0.0, -float(np.min(np.asarray(last.gap))))
    print(
        f"\n2. a straight rod in a torus (R {R:g} mm, lumen {a_t:g} mm, rod {length:.2f} mm, r {R_WIRE} mm), {n} edges"
    )
    print(
        f"   jaxcath: tip ({jtip[0]:.3f}, {jtip[1]:.3f}, {jtip[2]:.3f}) mm, wall force {jforce:.4f} N, "
        f"penetration {jpen:.1e} mm, status {ROD_STATUS_NAMES[int(last.status)]}; "
        f"{t1.s:.1f} s first call, {t2.s:.2f} s warm (10 insertion steps)"
    )
    if py:
        k = 50.0 * jforce / 0.01 if jforce > 0 else 1e3  # N/mm: 2e-4 mm penetration at jaxcath's force
        res = run_pyelastica(
            py,
            [
                {
                    "kind": "torus",
                    "length_mm": length,
                    "EI_Nmm2": EI,
                    "radius_mm": R_WIRE,
                    "elements": n,
                    "penalty_N_per_mm": k,
                    **TORUS,
                }
            ],
        )[0]
        ptip = np.asarray(res["tip_mm"])
        print(
            f"   PyElastica: tip ({ptip[0]:.3f}, {ptip[1]:.3f}, {ptip[2]:.3f}) mm, wall force "
            f"{res['wall_force_N']:.4f} N, penetration {res['max_penetration_mm']:.1e} mm (penalty {k:.3g} N/mm); "
            f"{res['time_s']:.1f} s, {res['steps']:,} steps" + ("" if res["at_rest"] else " (not at rest)")
        )
        print(
            f"   difference: tip {np.linalg.norm(ptip - jtip):.3f} mm, wall force "
            f"{100 * (res['wall_force_N'] - jforce) / jforce:+.2f}%"
        )

    # 3. a batch of cantilevers in one call
    if not args.quick:
        B = 256
        loads = np.linspace(0.5, 10.0, B) * EI / L_MM**2
        shape, p = uniform_rod(n + 1, L_MM, EI, radius_mm=R_WIRE, tip_force=(0.0, float(loads[-1]), 0.0))
        fr = load_steps(p)
        batch = jax.tree_util.tree_map(lambda v: jnp.repeat(v[None], B, axis=0), p)
        batch = batch._replace(tip_force=jnp.asarray(np.stack([np.zeros(B), loads, np.zeros(B)], 1)))
        with timed() as t1:
            sol = jax.block_until_ready(solve_rods(shape, batch, fractions=fr))
        with timed() as t2:
            sol = jax.block_until_ready(solve_rods(shape, batch, fractions=fr))
        st = np.asarray(sol.status)
        errs = [
            100 * np.hypot(*(np.asarray(sol.x[i, -1, :2]) / L_MM - np.array(elastica_tip(loads[i] * L_MM**2 / EI))))
            for i in range(0, B, 16)
        ]
        per = t2.s / B
        print(
            f"\n3. {B} cantilevers, alpha 0.5-10, one call: {t1.s:.1f} s first, {t2.s:.2f} s warm = "
            f"{per * 1e3:.1f} ms per rod; {int(np.sum(st == 0))} of {B} converged; tip error vs the elastica "
            f"(every 16th) max {max(errs):.4f}% of L"
        )
        if py and pe[0] is not None:
            pe_per = float(np.mean([r["time_s"] for r in pe]))
            print(
                f"   PyElastica: {pe_per:.1f} s per rod (mean of case 1) -> jaxcath batched is "
                f"{pe_per / per:,.0f}x faster per rod"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
