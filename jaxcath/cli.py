"""Command line: ``jaxcath sweep``, ``cohort``, ``sensitivity``, ``optimize``, ``centerline`` and
``export``.

Exit status:

* 0: done; the run folder is complete and every configuration's fits were sound.
* 2: a user error (a typo in a key, a value out of range, a bad file, a run id in use, a study
  too large for the memory limit, a full disk or a lost permission while writing): one
  ``jaxcath: error: ...`` line, no traceback, no run folder (a staging folder with finished
  blocks is kept for the same command to resume, and the line says so).
* 3: the run folder is complete, but some configurations have non-finite or infeasible fits;
  they are not ranked (``scores.csv``'s ``note`` column says which), so check them before
  trusting the ranking.
* 130, 143, 129: interrupted by SIGINT, SIGTERM or SIGHUP; no run folder is written (a run
  folder is complete or absent).
"""

from __future__ import annotations

import argparse
import contextlib
import shlex
import signal
import sys
import threading
from pathlib import Path

from .errors import JaxcathError, WriteError

#: Exit status of a complete run whose ranking leaves out configurations with failed fits.
EXIT_UNTRUSTED = 3


class Terminated(BaseException):
    """Raised in the main thread by SIGTERM or SIGHUP, like KeyboardInterrupt for SIGINT: every
    ``finally`` and ``except BaseException`` on the way out runs (staging folders go)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _signals_raise():
    """SIGTERM and SIGHUP raise :class:`Terminated` while the block runs (main thread only);
    the previous handlers come back after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = [s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s is not None]

    def handler(signum, frame):
        for s in sigs:  # a second signal while cleaning up must not interrupt the clean-up
            signal.signal(s, signal.SIG_IGN)
        raise Terminated(signum)

    old = {s: signal.signal(s, handler) for s in sigs}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _load(args: argparse.Namespace):
    from .config import load_config

    if args.config is not None and not Path(args.config).exists() and not args.config.endswith(".toml"):
        raise JaxcathError(f"'{args.config}' is neither a config file nor a key=value override")
    cfg = load_config(args.config, args.overrides)
    if cfg.score.note:  # eq. (11) kept as written; recorded in manifest.json and report.html too
        print(f"note: {cfg.score.note}")
    if cfg.fit.needs_x64:  # the application may set JAX's global state; the library never does
        import jax

        jax.config.update("jax_enable_x64", True)
    return cfg


def _print_summary(result) -> None:
    from .fit.solution import STATUS_NAMES

    s = result.scores
    order = s.order
    fmt_rank = lambda i: f"{s.rank[i]:>4}" if s.ranked[i] else "   -"
    print(
        f"{result.batch.n_configs} configurations, {result.n_problems} problems, "
        f"{result.n_lanes} solver lanes; fit {result.timings_s['fit']:.1f} s "
        f"(compile {result.timings_s['compile']:.1f} s), penetration {result.timings_s['penetration']:.1f} s, "
        f"total {result.timings_s['total']:.1f} s"
    )
    counts = ", ".join(f"{int((result.status == k).sum())} {n}" for k, n in STATUS_NAMES.items())
    print(f"problem status: {counts}")
    n_past = int((result.n_past_end > 0).sum())
    if n_past:  # said, so a designer knows why these vertices are not in d_p
        print(
            f"{n_past} problems have catheter vertices past a vessel end (a cap or cut "
            "face, not wall): left out of eq. (10), counted in results.zarr's n_past_end"
        )
    print(f"{'rank':>4}  {'name':<14} {'d_p':>9} {'theta':>7} {'score':>7}")
    for i in order[: min(10, len(order))]:
        print(f"{fmt_rank(i)}  {result.batch.names[i]:<14} {s.d_p[i]:9.3f} {s.theta[i]:7.3f} {s.score[i]:7.4f}")


def _trust(results) -> int:
    """Print one warning line and return :data:`EXIT_UNTRUSTED` when any ranking left out
    configurations with failed fits; 0 otherwise."""
    from .output.rundir import trust_note

    notes = [(r.aorta.name, trust_note(r)) for r in results]
    notes = [(n, t) for n, t in notes if t]
    if not notes:
        return 0
    where = (
        notes[0][1]
        if len(results) == 1
        else f"{notes[0][0]}: {notes[0][1]}" + (f" (and {len(notes) - 1} more patients)" if len(notes) > 1 else "")
    )
    print(f"jaxcath: warning: {where}; exit status {EXIT_UNTRUSTED}", file=sys.stderr)
    return EXIT_UNTRUSTED


def _cmd_sweep(args: argparse.Namespace) -> int:
    import time

    from . import runtime
    from .anatomy.load import load_estimate
    from .output.rundir import write_run
    from .output.staging import claim_run_folder
    from .output.store import open_store
    from .study.sweep import load_aorta, run_sweep

    cfg = _load(args)
    runtime.enable_cache()
    # claimed before the work: a clash with another run, or an unwritable output.root, is
    # found now rather than after the sweep; an interrupted run of the same id is resumed
    folder = claim_run_folder(cfg.output.root, cfg.output.run_id, resumable=True)
    with _keep_note(folder), folder:
        if folder.resumed:
            print(f"resuming run {folder.run_id} from its finished blocks")
        t0 = time.perf_counter()
        if (line := load_estimate(cfg.aorta.mesh)) is not None:
            print(line)  # a large mesh's wait announced before it starts
        aorta = load_aorta(cfg)
        for line in aorta.notes:
            print(f"aorta: {line}")
        t_aorta = time.perf_counter() - t0
        # prints the size first; refuses one too large; streams each block into the staging folder
        with _cluster_blocks(args.cluster, cfg, aorta, folder.staging) as remote:
            result = run_sweep(cfg, aorta, log=print, store=open_store(folder.staging, cfg), remote=remote)
        result.timings_s["aorta"] = t_aorta  # loading, repair and centre-line extraction
        result.timings_s["total"] += t_aorta
        path = write_run(result, figures=cfg.output.figures, folder=folder, command=args.command_line)
    print(f"run folder: {path}")
    if result.resumed_blocks:
        print(f"resumed: {result.resumed_blocks} of {result.blocks} blocks read back, not recomputed")
    _print_summary(result)
    return _trust([result])


@contextlib.contextmanager
def _cluster_blocks(spec: str, cfg, aorta, staging):
    """``run_sweep``'s ``remote`` for ``--cluster`` (the blocks as Dask tasks), or None; the
    client and a LocalCluster it started are closed on the way out."""
    if not spec:
        yield None
        return
    from .output.cluster import block_runner, client_for

    client, local = client_for(spec)
    try:
        yield block_runner(client, cfg, aorta, staging)
    finally:
        client.close()
        if local is not None:
            local.close()


@contextlib.contextmanager
def _keep_note(folder):
    """On the way out of an interrupted or failed run: one line saying where its finished
    blocks are kept and how to resume them; a full disk (or a lost permission) is one error line
    that says so itself (:func:`~jaxcath.output.staging.write_error`)."""
    from .output.staging import write_error

    note = True
    try:
        yield
    except WriteError:
        note = False
        raise
    except OSError as exc:
        err = write_error(exc, folder.staging)
        if err is None:
            raise
        note = False
        raise err from None
    finally:
        if folder.kept and note:
            print(
                f"jaxcath: the finished blocks are kept in {folder.staging}; the same command with "
                f"output.run_id={folder.run_id} resumes it",
                file=sys.stderr,
            )


def _check_patients(patients: list[str]) -> None:
    """``--patients`` takes every word after it: a ``key=value`` there was meant as an override."""
    bad = [p for p in patients if "=" in p and not Path(p).exists()]
    if bad:
        raise JaxcathError(
            f"'{bad[0]}' after --patients looks like a key=value override; put overrides before --patients"
        )


def _gradient_config(cfg, notes: list[str], converge: bool = True):
    """The config a gradient command fits with: the point-to-segment fit without the point-to-point
    polish (nearest-vertex correspondences make the solution a staircase in the design, whose
    derivative is zero almost everywhere), enough iterations that the fits are stationary points
    (the implicit derivative's assumption: with the default 2 x 2 steps, 2,890 of the default
    sweep's 7,793 problems stop at the iteration limit; with 6 x 3, 14; ``converge=False`` keeps
    the configured counts: ``optimize`` re-fits at every step and checks its answer exactly),
    and JAX's float64."""
    import dataclasses

    import jax

    f = cfg.fit
    if f.distance != "segment" or f.polish_iterations:
        notes.append(
            "fit.distance=segment fit.polish_iterations=0: gradients are of the point-to-segment fit "
            "(the point-to-point polish is piecewise constant in the design)"
        )
        f = dataclasses.replace(f, distance="segment", polish_iterations=0)
    it, outer, nb = max(f.iterations, 6), max(f.outer_iterations, 3), max(f.neighbour_iterations, 3)
    if converge and (it, outer, nb) != (f.iterations, f.outer_iterations, f.neighbour_iterations):
        notes.append(
            f"fit.iterations={it} fit.outer_iterations={outer} fit.neighbour_iterations={nb}: the implicit "
            "derivative needs converged fits"
        )
        f = dataclasses.replace(f, iterations=it, outer_iterations=outer, neighbour_iterations=nb)
    jax.config.update("jax_enable_x64", True)
    return dataclasses.replace(cfg, fit=f)


def _cmd_sensitivity(args: argparse.Namespace) -> int:
    import numpy as np

    from . import runtime
    from .output.sensitivity import write_sensitivity
    from .output.staging import claim_run_folder
    from .study.sensitivity import sensitivities
    from .study.sweep import load_aorta, run_sweep

    notes: list[str] = []
    cfg = _gradient_config(_load(args), notes)
    for line in notes:
        print(f"sensitivity: {line}")
    runtime.enable_cache()
    with claim_run_folder(cfg.output.root, cfg.output.run_id, prefix="sensitivity-") as folder:
        aorta = load_aorta(cfg)
        for line in aorta.notes:
            print(f"aorta: {line}")
        result = run_sweep(cfg, aorta, log=print)
        sens = sensitivities(result)
        path = write_sensitivity(result, sens, folder, shlex.split(args.command_line), notes)
    print(f"run folder: {path}")
    print(
        f"gradients of {len(sens.names)} configurations x {len(sens.parameters)} parameters in "
        f"{sens.seconds:.1f} s (fit {result.timings_s['fit']:.1f} s); d_ref {sens.d_ref:.3f} mm, "
        f"theta_ref {sens.theta_ref:.3f} rad"
    )
    order = np.argsort(np.where(np.isfinite(sens.score), sens.score, np.inf), kind="stable")
    print(f"{'name':<16} {'score':>7}  largest elasticities of the score")
    for c in order[:10]:
        e = np.where(sens.present[c], np.nan_to_num(sens.elasticity_score[c]), 0.0)
        top = np.argsort(-np.abs(e))[:3]
        print(
            f"{sens.names[c]:<16} {sens.score[c]:7.4f}  "
            + ", ".join(f"{sens.parameters[k].replace('components.', '')} {e[k]:+.2f}" for k in top)
        )
    return _trust([result])


def _cmd_optimize(args: argparse.Namespace) -> int:
    import dataclasses

    from . import runtime
    from .anatomy.load import load_anatomy
    from .output.optimized import write_optimized
    from .output.staging import claim_run_folder
    from .study.cohort import expand_patients, patient_names
    from .study.optimize import run_optimize

    notes: list[str] = []
    cfg = _gradient_config(_load(args), notes, converge=False)
    _check_patients(args.patients or [])
    for line in notes:
        print(f"optimize: {line}")
    runtime.enable_cache()
    with claim_run_folder(cfg.output.root, cfg.output.run_id, prefix="optimize-") as folder:
        if args.patients:
            specs = expand_patients(args.patients)
            aortas = [
                dataclasses.replace(load_anatomy(cfg.aorta, mesh=s), name=n)
                for s, n in zip(specs, patient_names(specs))
            ]
        else:
            aortas = [load_anatomy(cfg.aorta)]
        for a in aortas:
            for line in a.notes:
                print(f"aorta {a.name}: {line}")
        run = run_optimize(cfg, aortas, log=print)
        o = cfg.optimize
        from .output.rundir import provenance

        prov = provenance(aortas[0].source, cfg, args.command_line)
        for a in aortas[1:]:  # every patient's input files
            prov["inputs"].update(provenance(a.source)["inputs"])
        extra = {
            "command": shlex.split(args.command_line),
            "provenance": prov,
            "patients": [a.name for a in aortas],
            "d_ref_mm": [r[0] for r in run.refs],
            "theta_ref_rad": [r[1] for r in run.refs],
            "alpha": cfg.score.alpha,
            "beta": cfg.score.beta,
            "aggregate": o.aggregate,
            "steps": o.steps,
            "learning_rate_mm": o.learning_rate,
            "starts": o.starts,
            "sharpness_per_mm": o.sharpness,
            "smooth_max_rad": o.smooth_max,
            "surrogate_mesh_resolution_mm": o.mesh_resolution_mm,
            "penetration_distance": cfg.penetration.distance,
            "notes": notes,
            "timings_s": {k: round(float(v), 3) for k, v in run.timings_s.items()},
        }
        path = write_optimized(run.rows, run.grid[0], run.trace, run.grid_objective, run.final_objective, folder, extra)
    print(f"run folder: {path}")
    print(f"{'topology':<8} {'optimised':<18} {'objective':>9}   {'grid':<14} {'objective':>9}")
    for r in run.rows:
        print(
            f"{r['topology']:<8} {r['name']:<18} {r['objective']:9.4f}   {r['grid_name']:<14} "
            f"{r['grid_objective']:9.4f}  {r['note']}"
        )
    print(
        f"total {run.timings_s['total']:.1f} s (grid sweep {run.timings_s['grid_sweep']:.1f} s, optimisation "
        f"{run.timings_s['optimize']:.1f} s, re-evaluation {run.timings_s['re_evaluate']:.1f} s)"
    )
    return 0


def _cmd_cohort(args: argparse.Namespace) -> int:
    from .output.cohort import run_cohort_folder
    from .study.cohort import cohort_summary, cohort_table, expand_patients, failed_warning, solved

    cfg = _load(args)
    _check_patients(args.patients)
    specs = expand_patients(args.patients)
    from . import runtime
    from .output.staging import claim_run_folder

    runtime.enable_cache()
    claimed = claim_run_folder(cfg.output.root, cfg.output.run_id, prefix="cohort-", resumable=True)
    with _keep_note(claimed), claimed:
        print(f"cohort: {len(specs)} patients" + (f", resuming run {claimed.run_id}" if claimed.resumed else ""))
        results = run_cohort_folder(cfg, specs, claimed, cluster=args.cluster or "", command=args.command_line)
        folder = claimed.commit()
    t = cohort_table(results)
    warn, results = failed_warning(results), solved(results)  # cohort.on_error=skip: the others were solved
    print(f"cohort folder: {folder}")
    print("\n".join(cohort_summary(t, results)))
    trust = _trust(results)
    if warn:
        print(f"jaxcath: warning: {warn}; exit status {EXIT_UNTRUSTED}", file=sys.stderr)
    return EXIT_UNTRUSTED if warn else trust


def _cmd_centerline(args: argparse.Namespace) -> int:
    import os
    import tempfile

    import numpy as np

    from .anatomy.centerline import extract_centerline
    from .anatomy.load import anatomy_name, load_estimate, load_surface
    from .config import seed_point
    from .polyline import arc_length

    start = seed_point("--start", ",".join(args.start)) if args.start else None
    end = seed_point("--end", ",".join(args.end)) if args.end else None
    if (start is None) != (end is None):
        raise JaxcathError("--start and --end go together: give both seed points or neither")
    if args.spacing <= 0:
        raise JaxcathError(f"--spacing must be > 0, got {args.spacing}")
    out = Path(args.output) if args.output else Path(f"{anatomy_name(args.mesh)}_centerline.csv")
    if out.suffix.lower() != ".csv":
        raise JaxcathError(f"-o {out}: the centre line is written as CSV; name a .csv file")
    if out.is_dir():
        raise JaxcathError(f"-o {out}: is a directory; name a .csv file")
    if (line := load_estimate(args.mesh)) is not None:
        print(line)
    surf = load_surface(args.mesh, args.units)
    for line in surf.notes:
        print(line)
    res = extract_centerline(
        surf.vertices, surf.faces, start=start, end=end, spacing_mm=args.spacing, name=surf.name, caps=surf.caps
    )
    print(res.message)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", dir=out.parent)
        try:
            with os.fdopen(fd, "w") as fh:
                np.savetxt(fh, res.points, delimiter=",", header="x,y,z", comments="", fmt="%.6f")
            os.replace(tmp, out)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as exc:
        raise JaxcathError(f"-o {out}: cannot write: {exc.strerror}") from None
    print(
        f"wrote {out}: {len(res.points)} points, {arc_length(res.points)[-1]:.1f} mm, inscribed radius "
        f"{res.radius.min():.1f}-{res.radius.max():.1f} mm"
    )
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .output.export import export_mesh

    if args.config_name is None:
        raise JaxcathError("--name: name the configuration to export (as in scores.csv), e.g. --name mvmif-40-10")
    out = export_mesh(Path(args.run), args.config_name, args.position, Path(args.output))
    print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jaxcath", description="Patient-specific design of multi-component steerable catheters, batched in JAX."
    )
    import jaxcath  # the package's one version (jaxcath.__version__)

    from .meshes.io import UNIT_MM

    p.add_argument("--version", action="version", version=f"jaxcath {jaxcath.__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    sw = sub.add_parser("sweep", help="run the design study and write a run folder under outputs/")
    sw.add_argument("config", nargs="?", default=None, help="TOML config file (default: built-in defaults)")
    sw.add_argument("overrides", nargs="*", help="dotted key=value overrides, e.g. design.max_actuators=1")
    sw.add_argument(
        "--cluster",
        default="",
        metavar="local:N|tcp://HOST:PORT",
        help="solve the sweep's blocks (output.block_configs configurations each) as Dask tasks: local:N "
        "starts N worker processes here, tcp://HOST:PORT uses a running Dask scheduler (output.root "
        "must then be on a file system every worker sees)",
    )
    sw.set_defaults(func=_cmd_sweep)
    co = sub.add_parser("cohort", help="run the design study over several patients, serially or on a Dask cluster")
    co.add_argument("config", nargs="?", default=None, help="TOML config file (default: built-in defaults)")
    co.add_argument("overrides", nargs="*", help="dotted key=value overrides")
    co.add_argument(
        "--patients",
        nargs="+",
        required=True,
        metavar="SPEC",
        help="mesh files, folders of meshes, synthaorta:PATH#N, or synthaorta:PATH (every case)",
    )
    co.add_argument(
        "--cluster",
        default="",
        metavar="local:N|tcp://HOST:PORT",
        help="run the patients as Dask tasks: local:N starts N worker processes here, tcp://HOST:PORT "
        "uses a running Dask scheduler (output.root must then be on a file system every worker sees)",
    )
    co.set_defaults(func=_cmd_cohort)
    se = sub.add_parser(
        "sensitivity",
        help="gradients of d_p, theta and the score with respect to the design "
        "and the anatomy, by implicit differentiation through the fit",
    )
    se.add_argument("config", nargs="?", default=None, help="TOML config file (default: built-in defaults)")
    se.add_argument("overrides", nargs="*", help="dotted key=value overrides, e.g. design.only=mvmif-20-10")
    se.set_defaults(func=_cmd_sensitivity)
    op = sub.add_parser(
        "optimize",
        help="optimise actuator lengths continuously per topology (optax), "
        "re-evaluated exactly beside the best grid designs",
    )
    op.add_argument("config", nargs="?", default=None, help="TOML config file (default: built-in defaults)")
    op.add_argument("overrides", nargs="*", help="dotted key=value overrides, e.g. optimize.steps=20")
    op.add_argument(
        "--patients",
        nargs="+",
        metavar="SPEC",
        help="optimise over these patients (as cohort's), their worst case or mean (optimize.aggregate)",
    )
    op.set_defaults(func=_cmd_optimize)
    cl = sub.add_parser("centerline", help="extract a mesh's main-lumen centre line (access side -> valve)")
    cl.add_argument("mesh", help="mesh file (STL, OBJ, PLY, OFF, GLB, VTP, VTK) or synthaorta:PATH#N")
    cl.add_argument("--start", nargs=3, metavar=("X", "Y", "Z"), help="seed near the access end (mm)")
    cl.add_argument("--end", nargs=3, metavar=("X", "Y", "Z"), help="seed near the valve (mm)")
    cl.add_argument(
        "--units",
        choices=("auto", *UNIT_MM),
        default="auto",
        help="mesh units (default: auto, which decides between mm and m from the size)",
    )
    cl.add_argument("--spacing", type=float, default=3.97, help="point spacing in mm (default 3.97)")
    cl.add_argument("-o", "--output", help="output CSV (header x,y,z, mm); default <mesh>_centerline.csv here")
    cl.set_defaults(func=_cmd_centerline)
    ex = sub.add_parser("export", help="write a catheter mesh at one position of a run (PLY, STL, VTP or GLB)")
    ex.add_argument("run", help="run folder (outputs/<run-id>)")
    ex.add_argument("--name", dest="config_name", help="configuration name, e.g. mvmif-40-10 (as in scores.csv)")
    ex.add_argument("--config", dest="config_name", help=argparse.SUPPRESS)  # deprecated alias of --name
    ex.add_argument("--position", type=int, required=True, help="aorta centre-line point index j")
    ex.add_argument("-o", "--output", required=True, help="output file (.ply, .stl, .vtp or .glb)")
    ex.set_defaults(func=_cmd_export)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.command_line = shlex.join(["jaxcath", *argv])  # the manifest's provenance
    if (
        args.command in ("sweep", "cohort", "sensitivity", "optimize")
        and args.config is not None
        and "=" in args.config
    ):
        args.overrides = [args.config] + list(args.overrides)
        args.config = None
    from . import runtime

    runtime.setup(cache=False)  # XLA flags before JAX starts; sweep and cohort turn the cache on
    try:
        with _signals_raise():
            return args.func(args)
    except JaxcathError as exc:
        print(f"jaxcath: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk or a lost permission outside a run folder's own writers
        from .output.staging import write_error

        err = write_error(exc, Path(exc.filename).parent if exc.filename else Path.cwd())
        if err is None:
            raise
        print(f"jaxcath: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxcath: interrupted (SIGINT); no run folder was written", file=sys.stderr)
        return 130
    except Terminated as exc:
        name = signal.Signals(exc.signum).name
        print(f"jaxcath: terminated ({name}); no run folder was written", file=sys.stderr)
        return 128 + exc.signum


if __name__ == "__main__":
    sys.exit(main())
