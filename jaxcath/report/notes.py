"""What a run's pages and files say about it: whether its ranking can be trusted, and the
versions of the packages that computed it (``report.html``'s footer, ``manifest.json``)."""

from __future__ import annotations

import platform
from importlib import metadata

import numpy as np

__all__ = ["trust_note", "versions"]


def versions() -> dict[str, str]:
    """The Python version and those of jaxcath and the packages it computes with, by name."""
    out = {"python": platform.python_version()}
    for pkg in ("jaxcath", "jax", "jaxlib", "numpy", "scipy", "trimesh", "open3d", "matplotlib", "optax"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def trust_note(result) -> str:
    """One line on whether the ranking can be trusted (empty when it can): configurations with
    non-finite or infeasible fits are not ranked (see :func:`~jaxcath.study.score.score_configurations`)."""
    s = result.scores
    bad = np.nonzero(s.problems_failed > 0)[0]
    if len(bad) == 0:
        return ""
    names = ", ".join(str(result.batch.names[i]) for i in bad[:3]) + (", ..." if len(bad) > 3 else "")
    return (
        f"{len(bad)} of {result.batch.n_configs} configurations ({names}) have non-finite or infeasible "
        f"fits ({int(s.problems_failed.sum())} problems) and are not ranked"
    )
