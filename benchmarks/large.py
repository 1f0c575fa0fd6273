"""Benchmark: large sweeps and cohorts (issue 14), each as the CLI runs it, in a child process.

Cases (run from the repository root; each prints the wall time, the child's peak memory and
the stage split from the run folder's manifest):

    .venv/bin/python benchmarks/large.py default     # the default sweep cold (no compile cache),
                                                     # warm, then one configuration after it
    .venv/bin/python benchmarks/large.py sweep3      # design.max_actuators=3 design.length_step_mm=5
    .venv/bin/python benchmarks/large.py cohort N [local:W]  # builtin:0 .. builtin:N-1, serial or on W Dask workers

Extra ``key=value`` arguments go to the sweep. Goals (issue 14, 2 cores): default cold 15 s;
one configuration after the default <= 5 s of compiling; sweep3 <= 5 min and <= 2 GiB; a
100-patient cohort <= 15 min with bounded memory.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import ROOT, print_header, timed

JAXCATH = [sys.executable, "-m", "jaxcath.cli"]


def run(args: list[str], env: dict | None = None) -> tuple[float, float, str]:
    """Run ``jaxcath ARGS`` in a child process; wall seconds, the child's peak RSS (GiB), stdout."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    with timed() as t:
        p = subprocess.run(JAXCATH + args, cwd=ROOT, capture_output=True, text=True, env=env)
    wall = t.s
    if p.returncode not in (0, 3):
        sys.exit(f"jaxcath {' '.join(args)} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    # ru_maxrss of children is the largest child so far: report it only when it grew
    return wall, max(peak, before) / 2**20, p.stdout


def stages(folder: Path) -> str:
    m = json.loads((folder / "manifest.json").read_text())
    t = m["timings_s"]
    keys = ("aorta", "problems", "compile", "fit", "meshes", "penetration", "score", "write", "figures")
    # the statuses, so a timing is never reported for fits that did not converge
    counts = ", ".join(f"{n} {k}" for k, n in m["status_counts"].items() if n)
    return (
        f"{m['configurations']} configurations, {m['problems']} problems ({counts}), {m['lanes']} lanes, "
        f"{m['blocks']} blocks; " + ", ".join(f"{k} {t[k]:.1f}" for k in keys if k in t) + " s"
    )


def header() -> None:
    import jax  # noqa: F401  (this process's JAX, for the header; the cases run in child processes)

    print_header()


def case_default(tmp: Path, extra: list[str]) -> None:
    base = ["sweep", *extra, f"output.root={tmp}", "output.progress=false"]
    cold_env = dict(os.environ, JAXCATH_CACHE_DIR="")  # no persistent cache: everything compiles
    wall, peak, _ = run([*base, "output.run_id=cold"], cold_env)
    print(f"default sweep, cold (no compile cache): {wall:.1f} s wall, peak {peak:.2f} GiB; {stages(tmp / 'cold')}")
    run([*base, "output.run_id=prime"])  # fills the persistent cache for the warm runs
    wall, peak, _ = run([*base, "output.run_id=warm"])
    print(f"default sweep, warm cache: {wall:.1f} s wall, peak {peak:.2f} GiB; {stages(tmp / 'warm')}")
    wall, peak, _ = run([*base, "design.only=mvmif-20-10", "output.run_id=one"])
    m = json.loads((tmp / "one" / "manifest.json").read_text())
    print(
        f"one configuration after it: {wall:.1f} s wall, compile {m['timings_s']['compile']:.1f} s; "
        f"{stages(tmp / 'one')}"
    )


def case_sweep3(tmp: Path, extra: list[str]) -> None:
    args = [
        "sweep",
        "design.max_actuators=3",
        "design.length_step_mm=5",
        *extra,
        f"output.root={tmp}",
        "output.run_id=s3",
        "output.progress=false",
    ]
    wall, peak, out = run(args)
    size = next((line for line in out.splitlines() if line.startswith("size:")), "")
    print(
        f"{size}\nmax_actuators=3, 5 mm steps: {wall:.1f} s wall ({wall / 60:.1f} min), peak {peak:.2f} GiB; "
        f"{stages(tmp / 's3')}"
    )


def case_cohort(tmp: Path, n: int, cluster: str, extra: list[str]) -> None:
    args = [
        "cohort",
        *extra,
        f"output.root={tmp}",
        "output.run_id=c",
        "output.progress=false",
        "--patients",
        *[f"builtin:{i}" for i in range(n)],
    ] + (["--cluster", cluster] if cluster else [])
    wall, peak, _ = run(args)
    m = json.loads((tmp / "c" / "cohort.json").read_text())
    problems = sum(p["problems"] for p in m["patients"])
    print(
        f"cohort of {n} built-in aortas ({cluster or 'serial'}): {wall:.1f} s wall ({wall / 60:.1f} min), peak "
        f"{peak:.2f} GiB (the main process; Dask workers are separate processes), {problems} problems; "
        f"timings summed over patients: {m['timings_s']}"
    )


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("default", "sweep3", "cohort"):
        print(__doc__)
        return 2
    header()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if argv[0] == "default":
            case_default(tmp, argv[1:])
        elif argv[0] == "sweep3":
            case_sweep3(tmp, argv[1:])
        else:
            n = int(argv[1]) if len(argv) > 1 and argv[1].isdigit() else 100
            rest = argv[2:] if len(argv) > 1 and argv[1].isdigit() else argv[1:]
            cluster = rest[0] if rest and ":" in rest[0] and "=" not in rest[0] else ""
            case_cohort(tmp, n, cluster, [a for a in rest if a != cluster])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
