"""Real anatomy: centre lines and the design study on the shared SynthAorta cases and the
CathSim phantom.

    .venv/bin/python examples/real_anatomy.py [--data ../shared/data] [--figures docs/figures]
                                              [--no-study] [key=value ...]

1. Writes each SynthAorta case as one closed STL (flat cut ends, as segmentation tools deliver a
   lumen), reads it back as any mesh file is read (``load_mesh``: units, repair), extracts its
   centre line from the surface alone (no seeds) and compares it with the skeleton's main path:
   mean and max distance both ways, the end points, the largest turn between 4 mm segments.
2. Loads the CathSim phantom (STL in metres, open ends, branches, a thick wall), repairs it
   and extracts its centre line.
3. Draws each mesh with its centre line(s) in three orthographic projections
   (``docs/figures/real_<case>.png``).
4. Runs the paper's 110-configuration study on all four anatomies in one batched solve
   (``jaxcath cohort``), writes the cohort folder under ``outputs/`` and prints each case's
   ranking and the cohort's pick (the README's tables come from this output).
The data stay in ``../shared/data`` (their own licences); nothing is copied here.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def polyline_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) distance (mm) from each point of a (n, 3) to the polyline b (m, 3), densely sampled."""
    from scipy.spatial import cKDTree

    from jaxcath.polyline import resample_polyline

    return cKDTree(resample_polyline(b, 0.05)).query(a)[0]


def plot_centerlines(vertices, faces, lines, path, title):
    """Mesh (light) and labelled centre lines in the three orthographic projections."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    from jaxcath.report.figures import decimate_mesh

    v, f = decimate_mesh(vertices, faces, max_faces=12000)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.8))
    for ax, (i, k, lab) in zip(axes, [(0, 2, "x-z"), (1, 2, "y-z"), (0, 1, "x-y")]):
        tri = v[f][:, :, [i, k]]
        ax.add_collection(
            PolyCollection(tri, facecolor=(0.8, 0.5, 0.5, 0.05), edgecolor=(0.6, 0.3, 0.3, 0.06), linewidths=0.2)
        )
        for label, (pts, style) in lines.items():
            ax.plot(pts[:, i], pts[:, k], style, lw=1.6 if style.endswith("-") else 1.0, ms=2.5, label=label)
            ax.plot(pts[-1, i], pts[-1, k], "k*", ms=9)
        ax.plot([], [], "k*", ms=9, label="valve end")
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_xlabel(f"{lab[0]} [mm]")
        ax.set_ylabel(f"{lab[-1]} [mm]")
    handles, labels = axes[0].get_legend_handles_labels()
    seen = dict(zip(labels, handles))
    fig.legend(seen.values(), seen.keys(), loc="lower center", ncol=len(seen), fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--figures", default=str(ROOT / "docs" / "figures"))
    ap.add_argument("--no-study", action="store_true", help="centre lines only")
    ap.add_argument("overrides", nargs="*", help="config overrides for the study, e.g. fit.iterations=3")
    args = ap.parse_args(argv)
    from jaxcath import runtime

    runtime.xla_flags()
    from jaxcath.anatomy.centerline import extract_centerline
    from jaxcath.anatomy.load import spline_through
    from jaxcath.anatomy.synthaorta import available_cases, read_synthaorta
    from jaxcath.meshes.repair import load_mesh

    data, figs = Path(args.data), Path(args.figures)
    synth = data / "synthaorta" / "SynthAortaDataset"
    cathsim = data / "cathsim" / "low_tort.stl"
    if not synth.is_dir() or not cathsim.is_file():
        print(f"the shared data are not in {data}; pass --data")
        return 2
    figs.mkdir(parents=True, exist_ok=True)

    print("## Centre lines extracted from the mesh alone vs the SynthAorta skeleton\n")
    print(
        "| case | length | extracted -> skeleton mean / max | skeleton -> extracted mean / max | "
        "end points off | largest turn | valve rule | time |"
    )
    print("|---|---|---|---|---|---|---|---|")
    import tempfile

    import trimesh

    from jaxcath.polyline import turn_angles

    tmp = Path(tempfile.mkdtemp())
    for case in available_cases(synth):
        sa = read_synthaorta(synth, case)
        stl = tmp / f"{sa.name}.stl"
        trimesh.Trimesh(sa.vertices, sa.faces, process=False).export(stl)  # closed, flat-capped
        t0 = time.perf_counter()
        sv, sf, rep, _ = load_mesh(stl)
        res = extract_centerline(sv, sf, caps=rep.caps, name=sa.name)
        dt = time.perf_counter() - t0
        skel = spline_through(sa.main_path)
        d1, d2 = polyline_distance(res.points, skel), polyline_distance(skel, res.points)
        ends = max(np.linalg.norm(res.points[0] - skel[0]), np.linalg.norm(res.points[-1] - skel[-1]))
        rule = res.message.split(": ", 2)[-1].split(" (")[0] if "side branch" in res.message else res.message
        length = np.linalg.norm(np.diff(res.points, axis=0), axis=1).sum()
        print(
            f"| {sa.name} | {length:.0f} mm | {d1.mean():.2f} / {d1.max():.2f} mm | {d2.mean():.2f} / "
            f"{d2.max():.2f} mm | {ends:.1f} mm | {turn_angles(res.points).max():.0f} deg | {rule} | {dt:.1f} s |"
        )
        plot_centerlines(
            sa.vertices,
            sa.faces,
            {"extracted centre line": (res.points, "r-"), "SynthAorta skeleton (main path)": (sa.main_path, "bo--")},
            figs / f"real_{sa.name}.png",
            f"{sa.name}: centre line from the mesh alone (red) against the dataset's skeleton (blue)",
        )

    t0 = time.perf_counter()
    v, f, report, units = load_mesh(cathsim)
    res = extract_centerline(v, f, caps=report.caps, name="low_tort")
    dt = time.perf_counter() - t0
    print(f"\n## CathSim phantom ({dt:.1f} s load + repair + extraction)\n")
    print(
        f"- {units}\n- {report.summary()}\n- {res.message}\n- largest turn between 4 mm segments: "
        f"{turn_angles(res.points).max():.0f} deg"
    )
    shutil.rmtree(tmp, ignore_errors=True)
    plot_centerlines(
        v,
        f,
        {"extracted centre line": (res.points, "r-")},
        figs / "real_low_tort.png",
        "CathSim low_tort phantom (repaired lumen, caps added): extracted centre line",
    )

    if args.no_study:
        return 0
    from jaxcath.commands.cohort_folder import write_cohort
    from jaxcath.config import load_config
    from jaxcath.study.cohort import cohort_table, run_cohort

    cfg = load_config(ROOT / "configs" / "default.toml", ["output.progress=false", *args.overrides])
    runtime.enable_cache()
    specs = [f"synthaorta:{synth}#{n}" for n in available_cases(synth)] + [str(cathsim)]
    t0 = time.perf_counter()
    results = run_cohort(cfg, specs, log=lambda s: None)
    t_study = time.perf_counter() - t0
    folder = write_cohort(results, ROOT / cfg.output.root, figures=True)
    shutil.copy(folder / "cohort.png", figs / "cohort.png")
    t = cohort_table(results)
    r0 = results[0]
    print(f"\n## Design study on {len(results)} anatomies in one solve\n")
    print(
        f"{sum(r.n_problems for r in results):,} problems, {sum(r.n_lanes for r in results):,} lanes: "
        f"{t_study:.1f} s (loading {r0.timings_s['aorta']:.1f}, compile {r0.timings_s['compile']:.1f}, "
        f"fit {r0.timings_s['fit']:.1f}); cohort folder {os.path.relpath(folder, ROOT)}\n"
    )
    print("| rank | " + " | ".join(r.aorta.name for r in results) + " |")
    print("|---|" + "---|" * len(results))
    orders = [r.scores.order for r in results]
    for k in range(5):
        print(
            f"| {k + 1} | "
            + " | ".join(f"{r.batch.names[o[k]]} ({r.scores.score[o[k]]:.3f})" for r, o in zip(results, orders))
            + " |"
        )
    print("\n| cohort rank | configuration | " + " | ".join(t.patients) + " | mean | worst |")
    print("|---|---|" + "---|" * (len(results) + 2))
    for n, i in enumerate(t.order[:10], start=1):
        print(
            f"| {n} | {t.names[i]} | "
            + " | ".join(f"{s:.3f}" for s in t.score[i])
            + f" | {t.mean[i]:.3f} | {t.worst[i]:.3f} |"
        )
    print(f"\npick: {t.names[t.pick]}")
    for r in results:
        st = np.bincount(r.status, minlength=4)
        print(
            f"{r.aorta.name}: {r.n_problems} problems, status {st.tolist()} (converged, iteration limit, "
            f"non-finite, infeasible), centre line {r.aorta.centerline_length_mm:.0f} mm"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
