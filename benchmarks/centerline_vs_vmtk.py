"""jaxcath's centre lines against VMTK's ``vmtkcenterlines``, side by side on the same surfaces.

Run from the repository root::

    .venv/bin/python benchmarks/centerline_vs_vmtk.py

VMTK's wheels need Python >= 3.12, so VMTK lives in its own environment,
``benchmarks/.vmtk-venv`` (created on first use with ``pip install 'vmtk>=1.5,<1.6'``, which
brings VTK). ``$JAXCATH_VMTK_PYTHON``, if set, names a Python >= 3.12 that already has VMTK or
one to build the environment with; else the first Python >= 3.12
found (``python3.12``, ``python3.13`` on the PATH, then pyenv's versions). Where none is found
or VMTK does not install, the script says so and exits 0 (skipped).

Cases: SynthAorta 1-3 written as one closed STL each (flat cut ends), the same with their five
end faces removed (open; jaxcath caps them again, VMTK with ``vmtksurfacecapper -method
centerpoint`` before ``vmtkcenterlines``, since point-list seeds do not cap), and the CathSim
phantom (jaxcath's repaired lumen of the thick-walled model, given to VMTK as a closed STL). Seeds: the SynthAorta
skeleton's main-path ends (descending end, root), and for the phantom the two ends jaxcath
chose automatically; VMTK gets them as ``-seedselector pointlist``. jaxcath runs with the same
seeds and also without (automatic ends).

Per line: distance to VMTK's line (jaxcath's points over the span both lines cover, mean and
max; and the largest distance of any VMTK point, its ends included, from jaxcath's line), how
far jaxcath's line runs past VMTK's ends (VMTK stops where the largest inscribed sphere first
touches the end face, about a radius short of each cap), distance to the dataset skeleton
(natural cubic spline through its nodes; point to polyline), length, largest turn between
consecutive 4 mm segments, share of points inside the lumen, and the time of the centre-line
computation alone (jaxcath: ``extract_centerline``; VMTK: ``vmtkCenterlines.Execute``).
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from _common import print_header, timed

from jaxcath.anatomy.centerline import extract_centerline
from jaxcath.anatomy.load import spline_through
from jaxcath.anatomy.synthaorta import read_synthaorta
from jaxcath.anatomy.vessel_ends import find_vessel_ends
from jaxcath.meshes.repair import load_mesh
from jaxcath.meshes.scene import AortaScene
from jaxcath.polyline import arc_length, distance_to_polyline, resample_polyline, turn_angles

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
VENV = ROOT / "benchmarks" / ".vmtk-venv"
WORKER = ROOT / "benchmarks" / "vmtk_worker.py"


# --------------------------------------------------------------------------- VMTK's environment
def _version_ok(python: str) -> bool:
    try:
        out = subprocess.run(
            [python, "-c", "import sys; print(sys.version_info >= (3, 12))"], capture_output=True, text=True, timeout=30
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return out.returncode == 0 and out.stdout.strip() == "True"


def _has_vmtk(python: str) -> bool:
    r = subprocess.run([python, "-c", "import vmtk.vmtkscripts"], capture_output=True, timeout=120)
    return r.returncode == 0


def vmtk_python() -> tuple[str | None, str]:
    """The Python of an environment with VMTK, or None and why not."""
    given = os.environ.get("JAXCATH_VMTK_PYTHON")
    if given and _version_ok(given) and _has_vmtk(given):
        return given, f"VMTK from JAXCATH_VMTK_PYTHON={given}"
    venv_py = VENV / "bin" / "python"
    if venv_py.exists() and _has_vmtk(str(venv_py)):
        return str(venv_py), f"VMTK environment {VENV.relative_to(ROOT)}"
    candidates = [given] + [shutil.which(n) for n in ("python3.12", "python3.13")]
    candidates += sorted(glob.glob(os.path.expanduser("~/.pyenv/versions/3.1[2-9]*/bin/python3")))
    base = next((c for c in candidates if c and _version_ok(c)), None)
    if base is None:
        return None, "no Python >= 3.12 found (set JAXCATH_VMTK_PYTHON to one)"
    print(f"creating {VENV.relative_to(ROOT)} with {base} and installing vmtk (once; a few minutes)")
    try:
        subprocess.run([base, "-m", "venv", str(VENV)], check=True, capture_output=True, timeout=300)
        subprocess.run(
            [str(venv_py), "-m", "pip", "install", "-q", "vmtk>=1.5,<1.6"],
            check=True,
            capture_output=True,
            timeout=1800,
        )
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as exc:
        tail = getattr(exc, "stderr", b"") or b""
        return None, f"could not install vmtk with {base}: {tail.decode(errors='replace').strip()[-300:]}"
    if not _has_vmtk(str(venv_py)):
        return None, "vmtk installed but does not import"
    return str(venv_py), f"VMTK environment {VENV.relative_to(ROOT)} (new)"


def run_vmtk(python: str, surface: Path, start, end, out: Path, cap: bool) -> tuple[np.ndarray, float]:
    """VMTK's centre line (n, 3) mm source -> target and its computation time (s); ``cap``: close
    the open ends with ``vmtksurfacecapper`` first."""
    fmt = lambda p: " ".join(f"{x:.6f}" for x in p)  # noqa: E731
    r = subprocess.run(
        [python, str(WORKER), str(surface), fmt(start), fmt(end), str(out)] + ["--cap"] * cap,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    if r.returncode != 0:
        raise RuntimeError(f"vmtkcenterlines failed on {surface.name}: {r.stderr.strip()[-400:]}")
    z = np.load(out)
    return z["points"], float(z["seconds"])


# --------------------------------------------------------------------------- measures
def compare(line: np.ndarray, vmtk: np.ndarray) -> dict:
    """Distances between a jaxcath line and VMTK's (both (n, 3) mm, access first)."""
    dense = resample_polyline(line, 0.25)
    s = arc_length(dense)
    # the span both cover: jaxcath's points between the projections of VMTK's two end points
    ends = [int(np.argmin(np.linalg.norm(dense - p, axis=1))) for p in (vmtk[0], vmtk[-1])]
    a, b = min(ends), max(ends)
    common = distance_to_polyline(dense[a : b + 1], vmtk)
    return {
        "mean": float(common.mean()),
        "max": float(common.max()),
        "vmtk_max": float(distance_to_polyline(vmtk, dense).max()),
        "over_access": float(s[a]),
        "over_valve": float(s[-1] - s[b]),
    }


def describe(line: np.ndarray, scene: AortaScene, skeleton: np.ndarray | None) -> dict:
    d = distance_to_polyline(line, skeleton) if skeleton is not None else None
    return {
        "length": float(arc_length(line)[-1]),
        "turn": float(turn_angles(line).max()),
        "inside": float(1.0 - scene.outside(resample_polyline(line, 1.0)).mean()),
        "sk_mean": float(d.mean()) if d is not None else float("nan"),
        "sk_max": float(d.max()) if d is not None else float("nan"),
    }


# --------------------------------------------------------------------------- cases
def synth_cases(folder: Path):
    """(name, closed STL, open STL, seeds, skeleton) for SynthAorta 1-3."""
    import trimesh

    out = []
    for case in (1, 2, 3):
        c = read_synthaorta(DATA / "synthaorta", case, refinement=8)
        closed = folder / f"synthaorta-{case}-closed.stl"
        trimesh.Trimesh(c.vertices, c.faces, process=False).export(closed)
        drop = np.zeros(len(c.faces), bool)
        for e in find_vessel_ends(c.vertices, c.faces):
            drop[e.face_ids] = True
        opened = folder / f"synthaorta-{case}-open.stl"
        trimesh.Trimesh(c.vertices, c.faces[~drop], process=False).export(opened)
        skel = spline_through(c.main_path)
        out.append((f"synthaorta-{case}", closed, opened, (c.main_path[0], c.main_path[-1]), skel))
    return out


def main() -> int:
    python, why = vmtk_python()
    if python is None:
        print(f"skipped: {why}")
        return 0
    if not (DATA / "synthaorta" / "SynthAortaDataset").is_dir():
        print(f"skipped: SynthAorta data not found at {DATA / 'synthaorta'}")
        return 0
    print_header()
    print(f"VMTK: {why}; jaxcath: this environment ({sys.version.split()[0]})")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        surfaces = []
        for name, closed, opened, seeds, skel in synth_cases(tmp):
            surfaces += [(f"{name} closed", closed, seeds, skel), (f"{name} open", opened, seeds, skel)]
        phantom = DATA / "cathsim" / "low_tort.stl"
        if phantom.is_file():
            import trimesh

            v, f, rep, _ = load_mesh(phantom)
            auto = extract_centerline(v, f, caps=rep.caps, name=phantom.name)
            seeds = (auto.ends[auto.access_end].centre, auto.ends[auto.valve_end].centre)
            lumen = tmp / "low_tort-lumen.stl"
            trimesh.Trimesh(v, f, process=False).export(lumen)
            surfaces.append(("cathsim low_tort (lumen)", lumen, seeds, None))
        for label, path, (start, end), skel in surfaces:
            v, f, rep, _ = load_mesh(path)
            scene = AortaScene(v, f)
            vm, t_vm = run_vmtk(python, path, start, end, tmp / "vmtk.npz", cap=bool(rep.caps))
            rows.append((label, "VMTK", t_vm, None, describe(vm, scene, skel)))
            for how, kw in (("jaxcath seeds", dict(start=start, end=end)), ("jaxcath auto", {})):
                with timed() as t_ours:
                    res = extract_centerline(v, f, caps=rep.caps, name=path.name, spacing_mm=0.5, **kw)
                t = t_ours.s
                rows.append((label, how, t, compare(res.points, vm), describe(res.points, scene, skel)))
    _print(rows)
    return 0


def _print(rows) -> None:
    head = (
        "| surface | line | to VMTK mean / max, mm | VMTK's points max, mm | past VMTK's ends, mm | "
        "to skeleton mean / max, mm | length, mm | largest turn | inside | time, s |"
    )
    print(head)
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for label, how, t, cmp, d in rows:
        vm = "" if cmp is None else f"{cmp['mean']:.2f} / {cmp['max']:.2f}"
        vmx = "" if cmp is None else f"{cmp['vmtk_max']:.2f}"
        over = "" if cmp is None else f"{cmp['over_access']:.1f} / {cmp['over_valve']:.1f}"
        sk = "-" if np.isnan(d["sk_mean"]) else f"{d['sk_mean']:.2f} / {d['sk_max']:.2f}"
        print(
            f"| {label} | {how} | {vm} | {vmx} | {over} | {sk} | {d['length']:.0f} | {d['turn']:.0f} deg | "
            f"{100 * d['inside']:.0f}% | {t:.2f} |"
        )


if __name__ == "__main__":
    sys.exit(main())
