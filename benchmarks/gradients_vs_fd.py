"""Benchmark: the implicit gradients of ``jaxcath sensitivity`` against central finite
differences of full re-sweeps, and their cost against the forward fit (issue 13's goals).

1. **Accuracy.** A few configurations of different topologies are swept once at the base
   values in the gradient config (``fit.distance=segment fit.polish_iterations=0``, float64,
   ``penetration.distance=surface``) with converged-fit settings (20 x 3 LM steps from the
   geometric starts, 8 x 3 from the neighbours), and
   :func:`jaxcath.study.sensitivity.sensitivities` gives every d_p and theta gradient. For
   every (configuration, parameter) pair the study is swept again at ``p + h`` and ``p - h``
   (whole sweeps: new positions, windows, starts, fits and eq. 10) and
   ``(f(p + h) - f(p - h)) / 2h`` compared. One re-sweep changes one parameter of every
   configuration it holds (a shared component, the anatomy, or each configuration's own k-th
   actuator through its name, ``mvmif-20.01-10``); the problems of different configurations
   share no lanes, so these are the same problems as re-sweeping each alone, with the base
   sweep's padded shapes (other shapes round differently, which can flip a problem that sits
   at a switch between two minima).

   The model is piecewise smooth: the catheter's sample count (``ceil(L / 2.15)`` per part),
   the mesh template's ring counts, each window's aorta points (those within the catheter's
   length), the positions, and the fit's local minimum (which start wins, and where a minimum
   splits in two) are all steps. A pair is *smooth* for an output when nothing it depends on
   changed between the three sweeps (-h, base, +h): the sample and mesh-vertex counts; for
   d_p, the positions, windows and statuses of the problems in contact (d_pj > 0 in any of
   the three), none of them at the iteration limit, and no problem's d_pj jumps or kinks by
   enough to move the difference by 1%; for theta, its maximiser (position, actuator) and that
   problem's window and status, and its fit converged. A jump
   or kink is seen without the gradient: the two one-sided differences a = f(+h) - f(0) and
   b = f(0) - f(-h) differ by more than 10% (a smooth f has a - b = h^2 f'', orders of
   magnitude less at these steps). The others are listed with the reason.

   Relative error ``|grad - fd| / max(|fd|, floor)``, the floor 1e-3 of the median |fd| of the
   same output over the parameters of the same unit (per mm, or per unit of the anatomy's
   scales). Pairs whose gradient and difference are both below the floor (theta does not
   depend on the diameters or the lumen radius, d_p of a configuration out of contact is 0) are
   "zero" and left out of the median and p95. Goal: median <= 2%, p95 <= 10% over the smooth
   pairs. For d_p the comparison is also made **without the jumps**: the per-problem
   differences summed over the problems with no jump, kink or structural change, against the
   same problems' gradients (``problem_jacobians``), linearised as ``d d_p = sum_j d d_pj / (2
   d_p)``: the gradient of every smooth piece, tested on every pair. For errors over 10%, the
   problem contributing most is named, with what changed there.

2. **Cost.** The default 110-configuration study swept as ``jaxcath sensitivity`` does (the
   gradient config, the default iterations and float32 fit, JAX's x64 on), then
   ``sensitivities`` timed twice (the first includes compiling), with where its time goes,
   against the sweep's fit. Goal: all gradients in at most 2x the fit.

   ``--as-sensitivity`` sweeps instead exactly as ``jaxcath sensitivity`` does (the default
   iteration counts, converged by the fit's finish stage; the float32 fit; eq. (10) as
   configured); ``--h-mm 0.05,0.5`` (with ``--h-scale``, one step each) compares several steps
   side by side from one base sweep; and for eq. (11)'s score (its normalisers held at
   ``--score-refs``, default the base sweep's own) it prints the share of the non-zero pairs
   within 10% of the central difference, with the reasons for the others (issue 24's goal:
   >= 90%, the rest explained).

    .venv/bin/python benchmarks/gradients_vs_fd.py [--quick] [--no-cost] [--cost-only] [key=value ...]
    .venv/bin/python benchmarks/gradients_vs_fd.py --as-sensitivity --h-mm 0.05,0.5 --h-scale 1e-4,1e-3 \
        --configs mvif-40,mmvif-30-10 --parameters actuator_1_length_mm --no-cost
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from _common import print_header, timed

#: Configurations of different topologies: family 1 with one and two actuators, family 2; in
#: contact (d_p > 0) and not (vmif-20 and mvmif-20-10 touch no wall: only their theta is tested).
CONFIGS = ("mvif-40", "mvif-20", "vmif-20", "mmvif-30-40", "mmvif-10-60", "mmvif-40-10", "mvmif-20-10", "mvmif-90-20")
QUICK_CONFIGS = ("mvif-40", "mmvif-30-40", "mvmif-90-20")

#: Parameters tested: each configuration's own actuator lengths, then shared ones.
PARAMETERS = (
    "actuator_1_length_mm",
    "actuator_2_length_mm",
    "components.force.length_mm",
    "components.valve.length_mm",
    "components.valve.diameter_mm",
    "components.spacer.length_mm",
    "design.delta_mm",
    "aorta.scale",
    "aorta.radius_scale",
)

#: The gradient config (as ``jaxcath sensitivity``), float64, eq. (10) to the wall's triangles; the
#: actuator length range widened by half a millimetre so that 10 - h and 90 + h are valid names
#: (the range only checks names and enumerates the grid; it does not enter the fit).
BASE = [
    "output.progress=false",
    "fit.dtype=float64",
    "fit.distance=segment",
    "fit.polish_iterations=0",
    "penetration.distance=surface",
    "design.length_min_mm=9.5",
    "design.length_max_mm=90.5",
]
#: ``--as-sensitivity``: the fit as ``jaxcath sensitivity`` runs it (``commands.common.gradient_config``:
#: the default iterations, no raise, the finish stage converging them; the default float32 fit and
#: eq. (10) as configured), with the same widened length range.
AS_SENSITIVITY = [
    "output.progress=false",
    "fit.distance=segment",
    "fit.polish_iterations=0",
    "design.length_min_mm=9.5",
    "design.length_max_mm=90.5",
]
CONVERGED = ["fit.iterations=20", "fit.outer_iterations=3", "fit.neighbour_iterations=8", "fit.neighbour_rounds=3"]

#: One-sided differences that differ by more than this fraction of the larger are a kink or a jump.
ASYM = 0.1


def _fmt(x: float, w: int = 11) -> str:
    return f"{x:{w}.4g}" if np.isfinite(x) else f"{'nan':>{w}}"


def _asymmetric(a: float, b: float, tol: float) -> bool:
    """The one-sided differences a = f(+h) - f(0) and b = f(0) - f(-h) disagree (a kink or a jump)."""
    return abs(a - b) > ASYM * max(abs(a), abs(b)) and abs(a - b) > tol


class View:
    """One configuration's results in one sweep: d_p, theta, the sample and mesh-vertex counts
    and, per problem (keyed by its position j): d_pj, the winning start, the status, the
    vertices outside, the window's aorta point count and L_k |w_k|."""

    def __init__(self, r, name: str):
        from jaxcath.fit.problem import window_size
        from jaxcath.polyline import arc_length

        ci = list(r.batch.names).index(name)
        rows = np.nonzero(r.c == ci)[0]
        self.ci = ci
        self.d_p, self.theta = float(r.scores.d_p[ci]), float(r.scores.theta[ci])
        self.samples = int(r.batch.sample_mask[ci].sum())
        self.verts = int(r.mesh_batch().mask[ci].sum())
        j = r.j[rows]
        key = j.tolist()
        self.pen = dict(zip(key, r.penetration[rows].tolist()))
        self.kind = dict(zip(key, r.start_kind[rows].tolist()))
        self.status = dict(zip(key, r.status[rows].tolist()))
        self.n_out = dict(zip(key, r.n_outside[rows].tolist()))
        cl = r.aorta.centerline
        s = arc_length(cl)
        T = window_size(r.batch.length.max(), cl)
        L = float(r.batch.length[ci])
        # gather_problem's window: the aorta points within the catheter's length of q_j
        count = np.minimum(np.searchsorted(s, s[j] + L + 1e-3, side="right") - j, T)
        self.window = dict(zip(key, count.tolist()))
        bend = r.batch.actuator_length[ci][None] * np.linalg.norm(r.w[rows], axis=-1)  # (J, K)
        bend = np.where(r.batch.actuator_mask[ci][None], bend, 0.0)
        a, k = np.unravel_index(np.argmax(bend), bend.shape)
        self.arg = (int(j[a]), int(k))
        self.bend = {int(jj): b for jj, b in zip(j, bend)}


def _on_bound(r) -> tuple[int, int]:
    """Problems with an actuator on its curvature bound ``|w| = kappa_max`` (eq. 8), and how many
    of them stopped at the iteration limit."""
    norm = np.linalg.norm(r.w, axis=-1)
    on = (r.batch.actuator_mask[r.c] & (norm >= r.batch.kappa_max[r.c] * (1 - 1e-6))).any(axis=1)
    return int(on.sum()), int((on & (r.status == 1)).sum())


def _changes(label: str, vals) -> str | None:
    return None if len(set(vals)) == 1 else f"{label} " + "/".join(str(v) for v in vals)


def _pieces(views) -> dict:
    """Per problem in contact in any of the three sweeps: its one-sided differences of d_pj and
    what changed there (``lost``: not a position in every sweep; window, status; ``jump``: the
    one-sided differences disagree)."""
    vm, v0, vp = views
    out = {}
    for j in sorted({j for v in views for j, p in v.pen.items() if p > 0}):
        if any(j not in v.pen for v in views):
            out[j] = dict(lost=True, changed=["position"], jump=False, a=np.nan, b=np.nan)
            continue
        a, b = vp.pen[j] - v0.pen[j], v0.pen[j] - vm.pen[j]
        changed = [
            lab
            for lab, attr in (("window", "window"), ("status", "status"))
            if len({getattr(v, attr)[j] for v in views}) > 1
        ]
        out[j] = dict(lost=False, changed=changed, a=a, b=b, jump=_asymmetric(a, b, 1e-9 * (1.0 + abs(v0.pen[j]))))
    return out


def _reasons(views, out: str, h: float, fd: float, floor: float, pieces: dict) -> list[str]:
    """Why the output ``out`` of one pair is not smooth between the sweeps (-h, base, +h)."""
    from jaxcath.fit.initial import START_KINDS

    vm, v0, vp = views
    why = []
    c = _changes("samples", [v.samples for v in views])
    if c:
        why.append(c)
    scale = max(abs(fd), floor)
    if out == "d_p":
        dps = [v.d_p for v in views]
        if max(dps) == 0:
            return why
        if min(dps) == 0:
            why.append("contact onset (d_p " + "/".join(f"{x:.3g}" for x in dps) + ")")
        c = _changes("mesh vertices", [v.verts for v in views])
        if c:
            why.append(c)
        lost = [j for j, p in pieces.items() if p["lost"]]
        if lost:
            why.append(f"positions in contact come and go (j={lost})")
        for lab in ("window", "status"):
            bad = [j for j, p in pieces.items() if lab in p["changed"]]
            if bad:
                show = ", ".join(f"j={j}: " + "/".join(str(getattr(v, lab)[j]) for v in views) for j in bad[:3])
                more = ", ..." if len(bad) > 3 else ""
                why.append(f"{lab} change at {len(bad)} problem(s) in contact ({show}{more})")
        unconv = [j for j, p in pieces.items() if not p["lost"] and any(v.status[j] != 0 for v in views)]
        if unconv:
            why.append(
                f"{len(unconv)} problem(s) in contact not converged (iteration limit; j={unconv[:4]}"
                f"{'...' if len(unconv) > 4 else ''})"
            )
        # a jump or kink of one problem's d_pj that alone moves the difference of d_p by more
        # than 1% (d d_p = sum_j d d_pj / (2 d_p))
        jumps = []
        for j, p in pieces.items():
            effect = abs(p["a"] - p["b"]) / (2 * h) / (2 * max(v0.d_p, 1e-12)) if p["jump"] else 0.0
            if effect > 0.01 * scale:
                kinds = "/".join(START_KINDS[v.kind[j]] for v in views)
                onset = " (contact onset)" if min(v.pen[j] for v in views) == 0 else ""
                jumps.append(
                    (
                        effect,
                        f"j={j}: d_pj {vm.pen[j]:.5g}/{v0.pen[j]:.5g}/{vp.pen[j]:.5g}{onset}, "
                        f"start {kinds}, outside {vm.n_out[j]}/{v0.n_out[j]}/{vp.n_out[j]}",
                    )
                )
        if jumps:
            jumps.sort(reverse=True)
            why.append(
                f"d_pj jumps or kinks at {len(jumps)} problem(s) ("
                + "; ".join(x for _, x in jumps[:2])
                + ("; ..." if len(jumps) > 2 else "")
                + ")"
            )
    else:
        c = _changes("theta maximiser (j, k)", [v.arg for v in views])
        if c:
            why.append(c)
        rel = sorted({v.arg[0] for v in views if all(v.arg[0] in u.pen for u in views)})
        for lab in ("window", "status"):
            bad = [j for j in rel if len({getattr(v, lab)[j] for v in views}) > 1]
            if bad:
                why.append(
                    f"{lab} change at the maximiser (j={bad[0]}: "
                    + "/".join(str(getattr(v, lab)[bad[0]]) for v in views)
                    + ")"
                )
        if any(v.status[v.arg[0]] != 0 for v in views):
            why.append("the maximiser's fit is not converged (iteration limit)")
    f = [getattr(v, out) for v in views]
    a, b = f[2] - f[1], f[1] - f[0]
    if _asymmetric(a, b, h * floor):
        why.append(f"one-sided differences of {out} disagree ({a / h:.4g} vs {b / h:.4g} per unit)")
    return why


def within_ok(rows, tol: float = 0.10, share: float = 0.90) -> bool:
    """At least ``share`` of the non-zero pairs within ``tol`` (issue 24's goal for d(score)/dL)."""
    nz = [r_["rel"] for r_ in rows if not r_["zero"]]
    return bool(nz) and sum(e <= tol for e in nz) >= share * len(nz)


def accuracy(args, overrides) -> int:

    from jaxcath import load_config, run_sweep
    from jaxcath.catheter.design import configuration_from_name
    from jaxcath.catheter.params import design_parameters
    from jaxcath.fit.initial import START_KINDS
    from jaxcath.study import sensitivity as S
    from jaxcath.study.sensitivity import ANATOMY_PARAMETERS, sensitivities

    problem_jacobians = S.problem_jacobians

    names = list(QUICK_CONFIGS if args.quick else CONFIGS) if not args.configs else args.configs.split(",")
    params = list(PARAMETERS if not args.parameters else args.parameters.split(","))
    if args.as_sensitivity:
        base = AS_SENSITIVITY + overrides
    else:
        base = BASE + ([] if args.default_iterations else CONVERGED) + overrides
    probe = load_config(None, base)
    confs = {n: configuration_from_name(n, probe.components, probe.design) for n in names}  # valid, or an error
    names = [confs[n].name for n in names]

    def sweep(extra, only):
        return run_sweep(load_config(None, base + extra + ["design.only=" + ",".join(only)]))

    with timed() as t_base:
        r0 = sweep([], names)
    base_s = t_base.s
    with timed() as t_grad:
        sens = sensitivities(r0)
    grad_s = t_grad.s
    dp = design_parameters(r0.batch, r0.mesh_batch(), r0.cfg.components, r0.cfg.design)
    _, pen_j, _, jpen, jbend = problem_jacobians(r0, dp, 64)  # per problem, for the pieces and explanations
    col = {p: i for i, p in enumerate(sens.parameters)}
    print(f"overrides: {' '.join(base)}")
    print(
        f"base sweep: {len(names)} configurations ({', '.join(names)}), {r0.n_problems} problems; "
        f"sweep {base_s:.1f} s (fit {r0.timings_s['fit']:.1f} s, compile {r0.timings_s['compile']:.1f} s), "
        f"gradients {grad_s:.1f} s (mostly compiling); status: "
        + ", ".join(
            f"{n} {int(np.sum(r0.status == k))}"
            for k, n in enumerate(("converged", "iteration limit", "non-finite", "infeasible"))
        )
    )
    nb, nbi = _on_bound(r0)
    print(f"problems with an actuator on its curvature bound: {nb} ({nbi} of them at the iteration limit)")
    # the gradient pass poses in float64; a float32 fit's sweep posed (and so rounded) in float32
    tol = 1e-6 if r0.cfg.fit.dtype == "float64" else 1e-4
    if not np.allclose(pen_j, r0.penetration, rtol=tol, atol=tol):
        worst = np.max(np.abs(pen_j - r0.penetration) / np.maximum(np.abs(r0.penetration), tol))
        print(f"warning: the gradient pass's d_pj differ from the sweep's (largest relative {worst:.2g})")
    # the per-problem gradients add up to the configurations' (d d_p = sum_j d d_pj / (2 d_p))
    g_sum = np.zeros_like(sens.grad_d_p)
    np.add.at(g_sum, r0.c, jpen)
    g_sum = np.where(sens.d_p[:, None] > 0, g_sum / (2 * np.maximum(sens.d_p, 1e-300))[:, None], 0.0)
    if not np.allclose(g_sum, sens.grad_d_p, rtol=1e-9, atol=1e-12):
        print("warning: the per-problem gradients do not add up to grad_d_p")
    rowof = {(int(c), int(j)): i for i, (c, j) in enumerate(zip(r0.c, r0.j))}

    refs = args.score_refs or (sens.d_ref, sens.theta_ref)
    alpha, beta = r0.cfg.score.alpha, r0.cfg.score.beta
    totals = []
    for h_mm, h_scale in zip(args.h_mm, args.h_scale):
        views0 = {n: View(r0, n) for n in names}
        rows = []
        sweeps = 1
        with timed() as t_fd:
            for par in params:
                if par.startswith("actuator_"):
                    k = int(par.split("_")[1]) - 1
                    only = [n for n in names if len(confs[n].actuator_lengths_mm) > k]
                    if not only:
                        continue
                    side = {}
                    for sgn in (-1, 1):
                        renamed, vals = {}, {}
                        for n in only:
                            c = confs[n]
                            L = list(c.actuator_lengths_mm)
                            L[k] = round(L[k] + sgn * h_mm, 10)
                            new = configuration_from_name(
                                f"{n.split('-')[0]}-" + "-".join(f"{x:g}" for x in L), probe.components, probe.design
                            )
                            renamed[n], vals[n] = new.name, new.actuator_lengths_mm[k]
                        side[sgn] = (sweep([], [renamed[n] for n in only]), renamed, vals)
                else:
                    only = names
                    if par in ANATOMY_PARAMETERS:
                        step, x0 = h_scale, getattr(probe.aorta, par.split(".")[1])
                    elif par == "design.delta_mm":
                        step, x0 = h_mm, probe.design.delta_mm
                    else:
                        _, comp, q = par.split(".")
                        step, x0 = h_mm, getattr(getattr(probe.components, comp), q)
                    side = {}
                    for sgn in (-1, 1):
                        x = x0 + sgn * step
                        side[sgn] = (sweep([f"{par}={x!r}"], names), {n: n for n in names}, {n: x for n in names})
                sweeps += 2
                for n in only:
                    (rm, nm, xm), (rp, np_, xp) = side[-1], side[1]
                    views = (View(rm, nm[n]), views0[n], View(rp, np_[n]))
                    width = xp[n] - xm[n]
                    c0 = views0[n].ci
                    pieces = _pieces(views)
                    for out, grad in (("d_p", sens.grad_d_p), ("theta", sens.grad_theta)):
                        g = float(grad[c0, col[par]])
                        fd = (getattr(views[2], out) - getattr(views[0], out)) / width
                        rows.append(
                            dict(
                                config=n,
                                par=par,
                                out=out,
                                g=g,
                                fd=fd,
                                h=0.5 * width,
                                views=views,
                                col=col[par],
                                pieces=pieces,
                                c0=c0,
                            )
                        )
        fd_s = t_fd.s

        # the floor: 1e-3 of the median |fd| of the same output over the parameters of the same unit
        unit = lambda par: "1" if par in ANATOMY_PARAMETERS else "mm"
        floors = {}
        for out in ("d_p", "theta"):
            for u in ("mm", "1"):
                mags = [abs(r_["fd"]) for r_ in rows if r_["out"] == out and unit(r_["par"]) == u and r_["fd"] != 0]
                floors[(out, u)] = 1e-3 * float(np.median(mags)) if mags else 1e-9
        for row in rows:
            fl = floors[(row["out"], unit(row["par"]))]
            row["floor"] = fl
            row["zero"] = abs(row["g"]) <= fl and abs(row["fd"]) <= fl
            row["rel"] = abs(row["g"] - row["fd"]) / max(abs(row["fd"]), fl)
            row["why"] = (
                [] if row["zero"] else _reasons(row["views"], row["out"], row["h"], row["fd"], fl, row["pieces"])
            )
            row["rel_pieces"], row["excluded"] = np.nan, 0
            vm, v0, vp = row["views"]
            if (
                row["out"] == "d_p"
                and not row["zero"]
                and v0.d_p > 0
                and vm.samples == v0.samples == vp.samples
                and vm.verts == v0.verts == vp.verts
            ):
                # without the jumps: the problems with no jump, kink or structural change
                keep = [
                    j
                    for j, p in row["pieces"].items()
                    if not (p["lost"] or p["changed"] or p["jump"]) and all(v.status[j] == 0 for v in row["views"])
                ]
                drop = [j for j in row["pieces"] if j not in keep]
                scale = 1.0 / (2 * v0.d_p)
                fd_k = sum((vp.pen[j] - vm.pen[j]) / (2 * row["h"]) for j in keep) * scale
                g_k = sum(jpen[rowof[(row["c0"], j)], row["col"]] for j in keep) * scale
                g_all = sum(abs(jpen[rowof[(row["c0"], j)], row["col"]]) for j in row["pieces"] if j in v0.pen)
                g_drop = sum(abs(jpen[rowof[(row["c0"], j)], row["col"]]) for j in drop if j in v0.pen)
                row["rel_pieces"] = abs(g_k - fd_k) / max(abs(fd_k), fl)
                row["excluded"], row["excluded_share"] = len(drop), g_drop / max(g_all, 1e-300)

        pairs = sorted(
            {(r_["config"], r_["par"]) for r_ in rows}, key=lambda x: (names.index(x[0]), params.index(x[1]))
        )
        by = {(r_["config"], r_["par"], r_["out"]): r_ for r_ in rows}
        print(
            f"\n{len(pairs)} (configuration, parameter) pairs, {sweeps} sweeps ({fd_s:.0f} s of re-sweeps); "
            f"h = {h_mm:g} mm, {h_scale:g} for the scales"
        )
        short = lambda p: p.replace("components.", "").replace("_length_mm", ".L").replace("_mm", "")
        head = (
            f"{'configuration':<13} {'parameter':<16} {'grad d_p':>10} {'fd d_p':>10} {'rel':>8} {'w/o jumps':>13}  "
            f"{'grad theta':>11} {'fd theta':>11} {'rel':>8}  smooth?"
        )
        print(head)
        print("-" * len(head))
        for n, par in pairs:
            a, b = by[(n, par, "d_p")], by[(n, par, "theta")]
            tag = lambda r_: "0" if r_["zero"] else ("ok" if not r_["why"] else "no")
            rel = lambda r_: f"{'-':>8}" if r_["zero"] else f"{r_['rel']:8.2%}"
            pc = f"{'-':>13}" if not np.isfinite(a["rel_pieces"]) else f"{a['rel_pieces']:8.2%} ({a['excluded']:>2})"
            print(
                f"{n:<13} {short(par):<16} {_fmt(a['g'], 10)} {_fmt(a['fd'], 10)} {rel(a)} {pc}  "
                f"{_fmt(b['g'])} {_fmt(b['fd'])} {rel(b)}  d_p {tag(a)}, theta {tag(b)}"
            )
        print(
            "(rel: against the re-sweeps' central difference; w/o jumps: the same over the problems without a jump, "
            "kink or\n structural change (how many left out); 0: gradient and difference both below the floor; "
            "ok: smooth; no: see below)"
        )
        print(
            "floors: "
            + ", ".join(f"{o} per {'mm' if u == 'mm' else 'unit scale'} {f:.3g}" for (o, u), f in floors.items())
        )

        print("\nnot smooth:")
        for row in rows:
            if row["why"]:
                print(
                    f"  {row['config']:<13} {short(row['par']):<16} {row['out']:<5} rel {row['rel']:8.2%}: "
                    + "; ".join(row["why"])
                )

        print("\nerrors over 10%, the problem that contributes most (per-problem gradients from the gradient pass):")
        any_big = False
        for row in rows:
            if row["zero"] or row["rel"] <= 0.10:
                continue
            vm, v0, vp = row["views"]
            width = 2 * row["h"]
            common = [j for j in v0.pen if j in vm.pen and j in vp.pen]
            if row["out"] == "d_p":
                contrib = []
                for j in common:
                    i = rowof[(v0.ci, j)]
                    fdj = (vp.pen[j] - vm.pen[j]) / width
                    contrib.append((abs(fdj - jpen[i, row["col"]]), j, fdj, jpen[i, row["col"]]))
                if not contrib:
                    continue
                contrib.sort(reverse=True)
                tot = sum(x[0] for x in contrib)
                e, j, fdj, gj = contrib[0]
                what = (
                    f"d_pj {vm.pen[j]:.4g}/{v0.pen[j]:.4g}/{vp.pen[j]:.4g} mm^2, fd {fdj:.4g} vs grad {gj:.4g} "
                    f"({e / max(tot, 1e-300):.0%} of the summed per-problem discrepancy)"
                )
            else:
                j, k = v0.arg
                if j not in vm.bend or j not in vp.bend:
                    continue
                i = rowof[(v0.ci, j)]
                fdj = (vp.bend[j][k] - vm.bend[j][k]) / width
                what = (
                    f"maximiser actuator {k + 1}: L|w| {vm.bend[j][k]:.6g}/{v0.bend[j][k]:.6g}/{vp.bend[j][k]:.6g}, "
                    f"fd {fdj:.4g} vs grad {jbend[i, k, row['col']]:.4g}"
                )
            any_big = True
            kinds = "/".join(START_KINDS[v.kind[j]] if j in v.kind else "-" for v in (vm, v0, vp))
            print(
                f"  {row['config']:<13} {short(row['par']):<16} {row['out']:<5} rel {row['rel']:8.2%}: j={j}: {what}; "
                f"start {kinds}; window {'/'.join(str(v.window.get(j, '-')) for v in (vm, v0, vp))}; outside vertices "
                f"{'/'.join(str(v.n_out.get(j, '-')) for v in (vm, v0, vp))}"
            )
        if not any_big:
            print("  none")

        print("\nsummary (relative error; floors above):")
        for out in ("d_p", "theta"):
            sel = [r_ for r_ in rows if r_["out"] == out]
            smooth = [r_["rel"] for r_ in sel if not r_["zero"] and not r_["why"]]
            allnz = [r_["rel"] for r_ in sel if not r_["zero"]]
            n0 = sum(r_["zero"] for r_ in sel)
            line = f"  {out:<5}: {len(smooth)} smooth of {len(sel)} pairs ({n0} zero, "
            line += f"{len(allnz) - len(smooth)} not smooth)"
            if smooth:
                med, p95 = np.median(smooth), np.percentile(smooth, 95)
                ok = med <= 0.02 and p95 <= 0.10
                line += (
                    f": median {med:.3%}, p95 {p95:.3%}, max {max(smooth):.3%} -> goal (median <= 2%, p95 <= 10%) "
                    f"{'met' if ok else 'NOT met'}"
                )
            print(line)
            if allnz:
                print(
                    f"         all {len(allnz)} non-zero pairs, re-sweeps as they are: median {np.median(allnz):.3%}, "
                    f"p95 {np.percentile(allnz, 95):.2%}, max {max(allnz):.2%}"
                )
            pcs = [r_ for r_ in sel if np.isfinite(r_["rel_pieces"])]
            if pcs:
                e = [r_["rel_pieces"] for r_ in pcs]
                ex = sum(r_["excluded"] for r_ in pcs)
                share = np.median([r_["excluded_share"] for r_ in pcs])
                print(
                    f"         without the jumps, {len(pcs)} pairs: median {np.median(e):.3%}, p95 "
                    f"{np.percentile(e, 95):.2%}, max {max(e):.2%} ({ex} problem-pairs left out, carrying a median "
                    f"{share:.0%} of a pair's sum |grad d_pj|)"
                )
        both = [
            (n, p)
            for n, p in pairs
            if not by[(n, p, "d_p")]["why"]
            and not by[(n, p, "theta")]["why"]
            and not (by[(n, p, "d_p")]["zero"] and by[(n, p, "theta")]["zero"])
        ]
        print(
            f"  pairs smooth in both outputs (and not both zero): {len(both)} of {len(pairs)}; theta ties (terms "
            f"within {sens.theta_tie_rtol:.2g} of theta with different derivatives: midpoint): {sens.theta_ties}"
        )

        # eq. (11)'s score, S = alpha d_p / d_ref + beta theta / theta_ref with the normalisers
        # held (--score-refs): its gradient and its difference are the same combination of d_p's
        # and theta's, so a pair is off where either is, and for the same reasons
        ka, kb = alpha / refs[0], beta / refs[1]
        tied = dict(zip(map(str, sens.names), np.asarray(sens.theta_tie, bool)))
        srows = []
        for n, par in pairs:
            a_, b_ = by[(n, par, "d_p")], by[(n, par, "theta")]
            g_s, fd_s_ = ka * a_["g"] + kb * b_["g"], ka * a_["fd"] + kb * b_["fd"]
            fl = ka * a_["floor"] + kb * b_["floor"]
            zero = abs(g_s) <= fl and abs(fd_s_) <= fl
            rel = abs(g_s - fd_s_) / max(abs(fd_s_), fl)
            why = [f"d_p: {w}" for w in a_["why"]] + [f"theta: {w}" for w in b_["why"]]
            srows.append(dict(config=n, par=par, g=g_s, fd=fd_s_, zero=zero, rel=rel, why=why))
        print(
            f"\nscore (eq. 11, d_ref {refs[0]:.4g} mm, theta_ref {refs[1]:.4g} rad, alpha {alpha:g}, beta {beta:g}), "
            f"h = {h_mm:g} mm:"
        )
        for r_ in srows:
            if r_["zero"] or r_["rel"] <= 0.10:
                continue
            tag = " (theta tie: grad_theta is the tied terms' midpoint)" if tied.get(r_["config"]) else ""
            print(
                f"  {r_['config']:<13} {short(r_['par']):<16} grad {_fmt(r_['g'])} fd {_fmt(r_['fd'])} rel "
                f"{r_['rel']:8.2%}{tag}: " + ("; ".join(r_["why"]) or "smooth by every test above")
            )
        parts = []
        for out, sel in (
            ("score", srows),
            ("d_p", [by[(n, p_, "d_p")] for n, p_ in pairs]),
            ("theta", [by[(n, p_, "theta")] for n, p_ in pairs]),
        ):
            nz = [r_["rel"] for r_ in sel if not r_["zero"]]
            within = sum(e <= 0.10 for e in nz)
            unexplained = sum(1 for r_ in sel if not r_["zero"] and r_["rel"] > 0.10 and not r_["why"])
            med, p95 = (np.median(nz), np.percentile(nz, 95)) if nz else (np.nan, np.nan)
            parts.append(
                f"{out} {within} of {len(nz)} ({within / max(len(nz), 1):.0%}; median {med:.2%}, p95 {p95:.1%}; "
                f"{unexplained} over 10% not explained)"
            )
        line = f"h = {h_mm:g} mm, {h_scale:g} scale: " + ", ".join(parts)
        print(
            "  non-zero pairs within 10%: "
            + line
            + " -> goal (score >= 90%) "
            + ("met" if parts and within_ok(srows) else "NOT met")
        )
        totals.append(line)
    if len(totals) > 1:
        print("\nside by side (non-zero pairs within 10% of the central difference):")
        for line in totals:
            print("  " + line)
    return 0


class _Clock:
    """Wall time spent in wrapped functions (the benchmark's own instrumentation)."""

    def __init__(self):
        self.t = {}

    def wrap(self, key, fn, block=False):
        import jax

        def inner(*a, **k):
            with timed(self.t, key):
                out = fn(*a, **k)
                if block:
                    out = jax.block_until_ready(out)
            return out

        return inner


def cost(args, overrides) -> int:
    import jax

    import jaxcath.study.sensitivity as S
    from jaxcath import load_config, run_sweep

    cfg = load_config(None, ["output.progress=false", "fit.distance=segment", "fit.polish_iterations=0"] + overrides)
    with timed() as t_sweep:
        r = run_sweep(cfg)
    sweep_s = t_sweep.s
    fit, comp = r.timings_s["fit"], r.timings_s["compile"]
    print(
        f"\ncost: the default study as `jaxcath sensitivity` sweeps it (fit.distance=segment "
        f"fit.polish_iterations=0, fit.dtype={cfg.fit.dtype}, penetration.distance={cfg.penetration.distance}, "
        f"x64 {jax.config.jax_enable_x64})"
    )
    print(
        f"  sweep: {r.batch.n_configs} configurations, {r.n_problems} problems, {r.n_lanes} lanes; fit {fit:.1f} s, "
        f"compile {comp:.1f} s, penetration {r.timings_s['penetration']:.1f} s, total {sweep_s:.1f} s"
    )
    nb, nbi = _on_bound(r)
    print(
        "  status: "
        + ", ".join(
            f"{n} {int(np.sum(r.status == k))}"
            for k, n in enumerate(("converged", "iteration limit", "non-finite", "infeasible"))
        )
        + f"; problems with an actuator on its curvature bound: {nb} ({nbi} at the iteration limit); in contact: "
        f"{int(np.sum(r.n_outside > 0))}"
    )
    with timed() as t_first:
        s1 = S.sensitivities(r)
    first = t_first.s
    # the second call instrumented: host contacts (Open3D), the centre-line feet, the Jacobians
    from jaxcath.meshes.scene import AortaScene

    clock = _Clock()
    saved = (AortaScene.contacts, S.wall_feet, S._jacobians)
    # the scene comes from result.aorta.scene(): its class's method is wrapped for the call
    AortaScene.contacts = clock.wrap("contacts (Open3D ray casts + closest points, host)", AortaScene.contacts)
    S.wall_feet = clock.wrap("wall feet (numpy, host)", S.wall_feet)
    S._jacobians = clock.wrap("Jacobians (jacfwd through the implicit solve)", S._jacobians, block=True)
    try:
        with timed() as t_second:
            s2 = S.sensitivities(r)
        second = t_second.s
    finally:
        AortaScene.contacts, S.wall_feet, S._jacobians = saved
    same = np.allclose(np.nan_to_num(s1.grad_score), np.nan_to_num(s2.grad_score), rtol=1e-9, atol=1e-12)
    C, NPAR = s2.grad_d_p.shape
    print(
        f"  gradients: {C} configurations x {NPAR} parameters; first call {first:.1f} s (compiles), second "
        f"{second:.1f} s (same values: {same}); the second call:"
    )
    rest = second - sum(clock.t.values())
    for k, v in list(clock.t.items()) + [("the rest (gathers, posing, transfers, bookkeeping)", rest)]:
        print(f"    {k:<52} {v:7.2f} s  {v / second:5.1%}")
    print(
        f"    (the contacts test every real mesh vertex of the {r.n_problems} problems, "
        f"{int(r.mesh_batch().mask[r.c].sum()):,} vertices, {int(r.n_outside.sum()):,} outside; the sweep's "
        f"penetration stage screens most of them inside first)"
    )
    print(
        f"  ratio gradients / fit: {second / fit:.2f} warm, {first / fit:.2f} first call; "
        f"(first call) / (fit + compile) {first / (fit + comp):.2f} -> goal (<= 2x the fit) "
        f"{'met' if second <= 2 * fit else 'NOT met'}"
    )
    # what-if: only the problems that can have a non-zero gradient. d_pj is 0 with a zero
    # derivative where no vertex is outside, and theta's derivative is its maximiser's: the same
    # per-problem pass over the problems in contact and the configurations' theta maximisers
    import dataclasses

    from jaxcath.catheter.params import design_parameters

    problem_jacobians = S.problem_jacobians
    bend = r.batch.actuator_length[r.c] * np.linalg.norm(r.w, axis=-1)
    bend = np.where(r.batch.actuator_mask[r.c], bend, 0.0).max(axis=1)
    keep = r.n_outside > 0
    for ci in range(r.batch.n_configs):
        rows_c = np.nonzero(r.c == ci)[0]
        if len(rows_c):
            keep[rows_c[np.argmax(bend[rows_c])]] = True
    sub = dataclasses.replace(r, solutions=r.solutions.slice(keep))
    dp = design_parameters(r.batch, r.mesh_batch(), r.cfg.components, r.cfg.design)
    with timed() as t_only:
        problem_jacobians(sub, dp, 64)
    only = t_only.s
    print(
        f"  what-if, the same per-problem pass over only the {int(np.sum(r.n_outside > 0))} problems in contact and "
        f"the theta maximisers ({int(keep.sum())} of {r.n_problems}): {only:.1f} s (ratio {only / fit:.2f})"
    )
    for chunk in args.chunks:
        with timed() as t_a:
            S.sensitivities(r, chunk=chunk)
        a = t_a.s
        with timed() as t_b:
            S.sensitivities(r, chunk=chunk)
        b = t_b.s
        print(f"  chunk {chunk}: first {a:.1f} s, second {b:.1f} s (ratio {b / fit:.2f})")
    return 0


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK_CONFIGS)}")
    ap.add_argument("--configs", default="", help="comma-separated configuration names instead")
    ap.add_argument("--parameters", default="", help="comma-separated parameters instead")
    floats = lambda s: [float(x) for x in s.split(",") if x]
    ap.add_argument(
        "--h-mm", type=floats, default=[0.01], help="step(s) for lengths, diameters and delta (comma-separated)"
    )
    ap.add_argument(
        "--h-scale",
        type=floats,
        default=None,
        help="step(s) for aorta.scale and aorta.radius_scale, one per --h-mm (default 1e-4 each)",
    )
    ap.add_argument("--default-iterations", action="store_true", help="the default fit iterations, not 20 x 3")
    ap.add_argument(
        "--as-sensitivity",
        action="store_true",
        help="the fit exactly as `jaxcath sensitivity` runs it: the default iterations and fit.dtype, "
        "penetration.distance as configured (key=value overrides still apply)",
    )
    ap.add_argument(
        "--score-refs",
        type=floats,
        default=None,
        help="d_ref,theta_ref for eq. (11)'s score (default: the base sweep's own maxima)",
    )
    ap.add_argument("--no-cost", action="store_true")
    ap.add_argument("--cost-only", action="store_true")
    ap.add_argument(
        "--chunks",
        type=lambda s: [int(x) for x in s.split(",") if x],
        default=[],
        help="also time sensitivities with these chunk sizes (each compiles anew)",
    )
    args, overrides = ap.parse_known_args(argv)
    args.h_scale = args.h_scale or [1e-4] * len(args.h_mm)
    if len(args.h_scale) != len(args.h_mm):
        ap.error("--h-scale takes one step per --h-mm step")
    import jax

    jax.config.update("jax_enable_x64", True)  # as the CLI's gradient commands: float64 implicit solves
    from jaxcath import runtime

    runtime.setup()
    print_header()  # its JAX line says x64 is on
    if not args.cost_only:
        accuracy(args, overrides)
    if not args.no_cost:
        cost(args, overrides)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
