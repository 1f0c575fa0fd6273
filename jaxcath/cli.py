"""Command line: ``jaxcath sweep``, ``cohort``, ``centerline`` and ``export``.

User errors (a typo in a key, a bad value, a missing file) print one line and exit with status
2; no traceback, no run folder.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from .errors import JaxcathError


def _xla_env() -> None:
    """Set XLA:CPU options before JAX starts (see benchmarks/README.md for the measurements)."""
    if os.environ.get("JAXCATH_XLA_DEFAULTS", "1") != "1":
        return
    flags = os.environ.get("XLA_FLAGS", "")
    # XLA:CPU's YNNPACK reduction fusion makes the all-pairs distance kernels ~1.4x slower here
    if "ynn_fusion_type" not in flags:
        flags += " --xla_cpu_experimental_ynn_fusion_type=-reduce"
    # one virtual host device per core: lanes are split between them (shard_map), ~1.4-1.7x
    if "host_platform_device_count" not in flags:
        flags += f" --xla_force_host_platform_device_count={max(1, min(os.cpu_count() or 1, 8))}"
    os.environ["XLA_FLAGS"] = flags.strip()


def _compilation_cache() -> None:
    """Keep compiled programs between runs (JAX's persistent cache): a second sweep with the
    same shapes skips compilation. ``JAXCATH_CACHE_DIR=`` (empty) turns it off."""
    path = os.environ.get("JAXCATH_CACHE_DIR", str(Path.home() / ".cache" / "jaxcath" / "xla"))
    if not path:
        return
    import jax

    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # a read-only home: run without the cache
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _load(args: argparse.Namespace):
    from .config import load_config

    if args.config is not None and not Path(args.config).exists() and not args.config.endswith(".toml"):
        raise JaxcathError(f"'{args.config}' is neither a config file nor a key=value override")
    cfg = load_config(args.config, args.overrides)
    if cfg.output.run_id and (Path(cfg.output.root) / cfg.output.run_id).exists():
        raise JaxcathError(f"output.run_id: '{Path(cfg.output.root) / cfg.output.run_id}' already exists; "
                           "choose another run id")
    return cfg


def _print_summary(result) -> None:
    from .fit import STATUS_NAMES

    s = result.scores
    order = s["rank"].argsort()
    print(f"{result.batch.n_configs} configurations, {result.n_problems} problems, "
          f"{result.n_lanes} solver lanes; fit {result.timings_s['fit']:.1f} s "
          f"(compile {result.timings_s['compile']:.1f} s), penetration {result.timings_s['penetration']:.1f} s, "
          f"total {result.timings_s['total']:.1f} s")
    counts = ", ".join(f"{int((result.status == k).sum())} {n}" for k, n in STATUS_NAMES.items())
    print(f"problem status: {counts}")
    print(f"{'rank':>4}  {'name':<14} {'d_p':>9} {'theta':>7} {'score':>7}")
    for i in order[: min(10, len(order))]:
        print(f"{s['rank'][i]:>4}  {result.batch.names[i]:<14} {s['d_p'][i]:9.3f} {s['theta'][i]:7.3f} "
              f"{s['score'][i]:7.4f}")


def _cmd_sweep(args: argparse.Namespace) -> int:
    import time

    from .rundir import write_run
    from .sweep import load_aorta, run_sweep

    cfg = _load(args)
    _compilation_cache()
    t0 = time.perf_counter()
    aorta = load_aorta(cfg)
    for line in aorta.notes:
        print(f"aorta: {line}")
    t_aorta = time.perf_counter() - t0
    result = run_sweep(cfg, aorta)
    result.timings_s["aorta"] = t_aorta  # loading, repair and centre-line extraction
    result.timings_s["total"] += t_aorta
    folder = write_run(result, cfg.output.root, cfg.output.run_id, figures=cfg.output.figures)
    print(f"run folder: {folder}")
    _print_summary(result)
    return 0


def _cmd_cohort(args: argparse.Namespace) -> int:
    from .cohort import cohort_table, expand_patients, run_cohort, write_cohort

    cfg = _load(args)
    bad = [p for p in args.patients if "=" in p and not Path(p).exists()]
    if bad:
        raise JaxcathError(f"'{bad[0]}' after --patients looks like a key=value override; put overrides before "
                           "--patients")
    specs = expand_patients(args.patients)
    print(f"cohort: {len(specs)} patients")
    _compilation_cache()
    results = run_cohort(cfg, specs)
    folder = write_cohort(results, cfg.output.root, cfg.output.run_id, figures=cfg.output.figures)
    t = cohort_table(results)
    r0 = results[0]
    print(f"cohort folder: {folder}")
    print(f"{len(results)} patients, {sum(r.n_problems for r in results)} problems, "
          f"{sum(r.n_lanes for r in results)} lanes in one solve; fit {r0.timings_s['fit']:.1f} s "
          f"(compile {r0.timings_s['compile']:.1f} s)")
    print(f"{'':>4}  {'name':<14} " + " ".join(f"{p[:12]:>12}" for p in t["patients"]) + f" {'mean':>7} {'worst':>7}")
    for n, i in enumerate(t["order"][:10], start=1):
        print(f"{n:>4}  {t['names'][i]:<14} " + " ".join(f"{v:12.4f}" for v in t["score"][i])
              + f" {t['mean'][i]:7.4f} {t['worst'][i]:7.4f}")
    if t["pick"] >= 0:
        print(f"pick for the whole cohort: {t['names'][t['pick']]} (best worst-case score, "
              f"{t['worst'][t['pick']]:.4f})")
    else:
        print("no configuration fits every patient")
    return 0


def _cmd_centerline(args: argparse.Namespace) -> int:
    import os
    import tempfile

    import numpy as np

    from .anatomy import anatomy_name, load_surface
    from .aorta import arc_length
    from .centerline import extract_centerline
    from .config import seed_point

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
    surf = load_surface(args.mesh, args.units)
    for line in surf.notes:
        print(line)
    res = extract_centerline(surf.vertices, surf.faces, start=start, end=end, spacing_mm=args.spacing,
                             name=surf.name, caps=surf.caps)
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
    print(f"wrote {out}: {len(res.points)} points, {arc_length(res.points)[-1]:.1f} mm, inscribed radius "
          f"{res.radius.min():.1f}-{res.radius.max():.1f} mm")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .export import export_mesh

    out = export_mesh(Path(args.run), args.config_name, args.position, Path(args.output))
    print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="jaxcath", description="Patient-specific design of multi-component "
                                "steerable catheters, batched in JAX.")
    sub = p.add_subparsers(dest="command", required=True)
    sw = sub.add_parser("sweep", help="run the design study and write a run folder under outputs/")
    sw.add_argument("config", nargs="?", default=None, help="TOML config file (default: built-in defaults)")
    sw.add_argument("overrides", nargs="*", help="dotted key=value overrides, e.g. design.max_actuators=1")
    sw.set_defaults(func=_cmd_sweep)
    co = sub.add_parser("cohort", help="run the design study over several patients in one batched solve")
    co.add_argument("config", nargs="?", default=None, help="TOML config file (default: built-in defaults)")
    co.add_argument("overrides", nargs="*", help="dotted key=value overrides")
    co.add_argument("--patients", nargs="+", required=True, metavar="SPEC",
                    help="mesh files, folders of meshes, synthaorta:PATH#N, or synthaorta:PATH (every case)")
    co.set_defaults(func=_cmd_cohort)
    cl = sub.add_parser("centerline", help="extract a mesh's main-lumen centre line (access side -> valve)")
    cl.add_argument("mesh", help="mesh file (STL, OBJ, PLY, OFF, GLB, VTP, VTK) or synthaorta:PATH#N")
    cl.add_argument("--start", nargs=3, metavar=("X", "Y", "Z"), help="seed near the access end (mm)")
    cl.add_argument("--end", nargs=3, metavar=("X", "Y", "Z"), help="seed near the valve (mm)")
    cl.add_argument("--units", choices=("auto", "mm", "m"), default="auto", help="mesh units (default: auto)")
    cl.add_argument("--spacing", type=float, default=3.97, help="point spacing in mm (default 3.97)")
    cl.add_argument("-o", "--output", help="output CSV (header x,y,z, mm); default <mesh>_centerline.csv here")
    cl.set_defaults(func=_cmd_centerline)
    ex = sub.add_parser("export", help="write a catheter mesh at one position of a run (PLY or STL)")
    ex.add_argument("run", help="run folder (outputs/<run-id>)")
    ex.add_argument("--config", dest="config_name", required=True, help="configuration name, e.g. mvmif-40-10")
    ex.add_argument("--position", type=int, required=True, help="aorta centre-line point index j")
    ex.add_argument("-o", "--output", required=True, help="output file (.ply or .stl)")
    ex.set_defaults(func=_cmd_export)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command in ("sweep", "cohort") and args.config is not None and "=" in args.config:
        args.overrides = [args.config] + list(args.overrides)
        args.config = None
    _xla_env()
    try:
        return args.func(args)
    except JaxcathError as exc:
        print(f"jaxcath: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxcath: interrupted; no run folder was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
