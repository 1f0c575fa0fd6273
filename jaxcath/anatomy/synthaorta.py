"""Reader for the public SynthAorta dataset (Bošnjak & Melito, arXiv 2409.08635).

The dataset is distributed as raw little-endian binary arrays::

    SynthAortaDataset/
        MeshNodes/MeshNodes_N.bin                       float32 (n, 3), mm, refinement 8
        ConnectivityMatrices/ConnMatBdry_Ord_1_Ref_R.bin uint32 (q, 4), one-based boundary quads
        ConnectivityMatrices/GlobalInds_Ord_1_Ref_R.bin  uint32 (n_R,), one-based (R < 8 only)
        ConnectivityMatrices/Skeleton_ConnMat.bin        uint32 (27, 2), one-based, all cases
        SkeletonData/SkeletonNodes_N.bin                 float32 (28, 3), mm
        SkeletonData/SkeletonRadii_N.bin                 float32 (28,), mm

The boundary quads of the hexahedral volume mesh form the closed lumen surface (the vessel
ends are flat cut faces). The skeleton is a tree: the main aorta (descending thoracic end ->
arch -> ascending aorta at the root) plus three supra-aortic branches.

Host-side numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import JaxcathError
from ..meshes.geometry import signed_volume
from ..meshes.scene import check_watertight
from ..polyline import arc_length

__all__ = [
    "SynthAortaCase",
    "parse_spec",
    "read_synthaorta",
    "available_cases",
    "resolve_dataset",
    "main_skeleton_path",
]

_PREFIX = "synthaorta:"
_REFINEMENTS = (1, 2, 4, 8)
_SUBDIRS = ("MeshNodes", "SkeletonData", "ConnectivityMatrices")


@dataclass(frozen=True)
class SynthAortaCase:
    """One SynthAorta case: closed lumen surface and skeleton (centre-line tree).

    Attributes
    ----------
    name : str
        ``"synthaorta-N"``.
    vertices : (V, 3) float64, mm
        Surface nodes (only those referenced by the boundary quads, reindexed).
    faces : (F, 3) int64
        Triangles, two per boundary quad, wound with outward normals; F = 2 * quads.
    skeleton : (K, 3) float64, mm
        Skeleton nodes (K = 28 in the released data).
    skeleton_radii : (K,) float64, mm
        Lumen radius at each skeleton node.
    skeleton_edges : (K - 1, 2) int64
        Zero-based skeleton edges (a tree).
    main_nodes : (M,) int64
        Skeleton node indices of the main aorta, ordered access side -> valve.
    main_path : (M, 3) float64, mm
        ``skeleton[main_nodes]``: the main aorta centre line from the descending-thoracic end
        (access side) to the ascending-aorta end at the root (valve side).
    main_radius : (M,) float64, mm
        ``skeleton_radii[main_nodes]``.
    case : int
        Case number N.
    refinement : int
        Boundary-mesh refinement R in {1, 2, 4, 8}.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    skeleton: np.ndarray
    skeleton_radii: np.ndarray
    skeleton_edges: np.ndarray
    main_nodes: np.ndarray
    main_path: np.ndarray
    main_radius: np.ndarray
    case: int
    refinement: int


# --------------------------------------------------------------------------- paths
def resolve_dataset(path) -> Path:
    """The dataset folder (the one holding MeshNodes/, SkeletonData/, ConnectivityMatrices/).

    ``path`` may be that folder or its parent containing ``SynthAortaDataset/``.
    """
    p = Path(path).expanduser()
    for cand in (p, p / "SynthAortaDataset"):
        if all((cand / d).is_dir() for d in _SUBDIRS):
            return cand
    if not p.exists():
        raise JaxcathError(
            f"synthaorta: folder {p} does not exist; give the SynthAortaDataset "
            "folder (with MeshNodes/, SkeletonData/, ConnectivityMatrices/)"
        )
    raise JaxcathError(
        f"synthaorta: {p} is not a SynthAorta dataset folder (expected MeshNodes/, "
        "SkeletonData/ and ConnectivityMatrices/ in it or in SynthAortaDataset/)"
    )


def available_cases(path) -> list[int]:
    """Sorted case numbers N with a ``MeshNodes/MeshNodes_N.bin`` in the dataset folder."""
    folder = resolve_dataset(path)
    out = []
    for f in (folder / "MeshNodes").glob("MeshNodes_*.bin"):
        tail = f.stem.split("_", 1)[1]
        if tail.isdigit():
            out.append(int(tail))
    return sorted(out)


def parse_spec(spec: str) -> tuple[Path, int]:
    """Split ``"synthaorta:PATH#N"`` into (dataset folder, case number N).

    Raises a one-line :class:`JaxcathError` if the prefix or ``#N`` is missing, N is not an
    integer, the folder is missing, or case N is not in the folder (the message lists the cases
    present).
    """
    if not isinstance(spec, str) or not spec.startswith(_PREFIX):
        raise JaxcathError(f"not a SynthAorta spec: {spec!r}; write synthaorta:PATH#N")
    body = spec[len(_PREFIX) :]
    if "#" not in body:
        raise JaxcathError(
            f"{spec!r}: missing the case number; write synthaorta:PATH#N (e.g. synthaorta:../shared/data/synthaorta#1)"
        )
    path_s, case_s = body.rsplit("#", 1)
    if not path_s:
        raise JaxcathError(f"{spec!r}: missing the dataset folder; write synthaorta:PATH#N")
    try:
        case = int(case_s.strip())
    except ValueError:
        raise JaxcathError(f"{spec!r}: case number {case_s!r} is not an integer; write synthaorta:PATH#N") from None
    folder = resolve_dataset(path_s)
    cases = available_cases(folder)
    if case not in cases:
        raise JaxcathError(
            f"{spec!r}: case {case} is not in {folder}; available cases: {', '.join(map(str, cases)) or 'none'}"
        )
    return folder, case


# --------------------------------------------------------------------------- binary files
def _read_bin(path: Path, dtype, width: int, count: int | None = None) -> np.ndarray:
    """Read a raw array of ``width`` columns; check that the file size fits (count rows if given)."""
    if not path.is_file():
        raise JaxcathError(f"synthaorta: file {path} is missing")
    item = np.dtype(dtype).itemsize * width
    size = path.stat().st_size
    if size == 0 or size % item or (count is not None and size != count * item):
        want = f"{count} x {item} bytes" if count is not None else f"a multiple of {item} bytes"
        raise JaxcathError(
            f"synthaorta: file {path} has {size} bytes, expected {want} (truncated or corrupt); download it again"
        )
    a = np.fromfile(path, dtype=np.dtype(dtype).newbyteorder("<"))
    return a.reshape(-1, width) if width > 1 else a


def _one_based(idx: np.ndarray, n: int, path: Path, target: Path) -> np.ndarray:
    """Zero-based int64 copy of one-based indices read from ``path`` into the ``n`` rows of
    ``target``, checked to lie in 1..n."""
    idx = idx.astype(np.int64)
    if idx.size and (idx.min() < 1 or idx.max() > n):
        raise JaxcathError(
            f"synthaorta: file {path} has indices {idx.min()}..{idx.max()} but "
            f"{target} has {n} rows (one of them is truncated or they do not "
            "match); download the dataset again"
        )
    return idx - 1


# --------------------------------------------------------------------------- surface
def _surface(nodes: np.ndarray, quads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compact the quad nodes and split each quad into two outward triangles.

    Returns vertices (V, 3) float64 mm and faces (2q, 3) int64.
    """
    used, inv = np.unique(quads, return_inverse=True)
    q = inv.reshape(quads.shape).astype(np.int64)
    verts = nodes[used].astype(np.float64)
    faces = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    if signed_volume(verts, faces) < 0:  # quads wound inward: flip every triangle
        faces = faces[:, ::-1].copy()
    return verts, faces


# --------------------------------------------------------------------------- skeleton
def _adjacency(n: int, edges: np.ndarray) -> list[list[int]]:
    """Adjacency lists of an undirected graph with ``n`` nodes."""
    adj = [[] for _ in range(n)]
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    return adj


def _path(adj, a: int, b: int) -> list[int]:
    """The unique node path a -> b in a tree (breadth-first search)."""
    prev = {a: -1}
    queue = [a]
    for u in queue:
        if u == b:
            break
        for w in adj[u]:
            if w not in prev:
                prev[w] = u
                queue.append(w)
    out = [b]
    while out[-1] != a:
        out.append(prev[out[-1]])
    return out[::-1]


def main_skeleton_path(
    points: np.ndarray, radii: np.ndarray, edges: np.ndarray, name: str = "skeleton"
) -> tuple[np.ndarray, str]:
    """Main-aorta node path through a skeleton tree, ordered descending end -> valve.

    The main aorta is the leaf-to-leaf path with the largest mean radius (the supra-aortic
    branch tips are narrow); it is checked to be the longest leaf-to-leaf path too (in
    arc length), and the message says so. Of its two ends, the valve (root) end is the one
    nearer along the path to the first branch junction: the ascending aorta is short
    (~50-80 mm to the first arch branch), the descending thoracic aorta long.

    Parameters
    ----------
    points : (K, 3) float, mm
    radii : (K,) float, mm
    edges : (K - 1, 2) int, zero-based

    Returns
    -------
    nodes : (M,) int64
        Main path node indices, access (descending) end first.
    message : str
        One line describing the choice.
    """
    k = len(points)
    adj = _adjacency(k, edges)
    if len(edges) != k - 1 or len(_path_reach(adj)) != k:
        raise JaxcathError(f"{name}: the skeleton is not a tree ({k} nodes, {len(edges)} edges)")
    deg = np.array([len(a) for a in adj])
    leaves = np.flatnonzero(deg == 1)
    best, best_len = None, None
    for i, a in enumerate(leaves):
        for b in leaves[i + 1 :]:
            p = _path(adj, int(a), int(b))
            score = float(np.mean(radii[p]))
            length = float(arc_length(points[p])[-1])
            if best is None or score > best[0]:
                best = (score, p, length)
            if best_len is None or length > best_len[0]:
                best_len = (length, p)
    if best is None or best_len is None:  # a single node: no leaf-to-leaf path at all
        raise JaxcathError(f"{name}: the skeleton has fewer than two leaves ({k} nodes)")
    _, p, length = best
    longest = {best_len[1][0], best_len[1][-1]} == {p[0], p[-1]}
    s = arc_length(points[p])
    junc = [i for i, u in enumerate(p) if deg[u] >= 3]
    if not junc:
        raise JaxcathError(f"{name}: the skeleton has no branches; cannot tell the valve end")
    to_first, from_last = s[junc[0]], s[-1] - s[junc[-1]]
    if to_first < from_last:  # the path starts at the root: reverse to start at the access end
        p = p[::-1]
        to_valve, to_access = to_first, from_last
    else:
        to_valve, to_access = from_last, to_first
    msg = (
        f"{name}: main path {p[0] + 1}->{p[-1] + 1} (one-based), {len(p)} nodes, "
        f"{length:.0f} mm, mean radius {best[0]:.1f} mm "
        f"({'also' if longest else 'NOT'} the longest leaf-to-leaf path); valve end "
        f"{to_valve:.0f} mm from its nearest branch junction vs {to_access:.0f} mm"
    )
    return np.asarray(p, np.int64), msg


def _path_reach(adj) -> set:
    """Nodes reachable from node 0 (connectivity check)."""
    seen = {0}
    stack = [0]
    while stack:
        u = stack.pop()
        for w in adj[u]:
            if w not in seen:
                seen.add(w)
                stack.append(w)
    return seen


# --------------------------------------------------------------------------- reader
def read_synthaorta(path, case: int, refinement: int = 8, check: bool = True) -> SynthAortaCase:
    """Read one SynthAorta case.

    Parameters
    ----------
    path : str or Path
        The ``SynthAortaDataset`` folder, or its parent.
    case : int
        Case number N (``MeshNodes_N.bin``).
    refinement : int
        Boundary-mesh refinement R in {1, 2, 4, 8} (R = 8 has 26,624 triangles; R = 4 has 6,656).
    check : bool
        Check that the surface is closed (watertight); default True.

    Returns
    -------
    SynthAortaCase
    """
    folder = resolve_dataset(path)
    name = f"synthaorta-{int(case)}"
    if refinement not in _REFINEMENTS:
        raise JaxcathError(f"{name}: refinement {refinement!r} is not one of {_REFINEMENTS}")
    cases = available_cases(folder)
    if case not in cases:
        raise JaxcathError(
            f"{name}: case {case} is not in {folder}; available cases: {', '.join(map(str, cases)) or 'none'}"
        )
    cm = folder / "ConnectivityMatrices"
    f_nodes = folder / "MeshNodes" / f"MeshNodes_{case}.bin"
    nodes = _read_bin(f_nodes, np.float32, 3)
    if refinement < 8:  # coarser meshes index a subset of the refinement-8 nodes
        f_glob = cm / f"GlobalInds_Ord_1_Ref_{refinement}.bin"
        nodes = nodes[_one_based(_read_bin(f_glob, np.uint32, 1), len(nodes), f_glob, f_nodes)]
        f_nodes = f_glob
    f_quads = cm / f"ConnMatBdry_Ord_1_Ref_{refinement}.bin"
    quads = _one_based(_read_bin(f_quads, np.uint32, 4), len(nodes), f_quads, f_nodes)
    vertices, faces = _surface(nodes, quads)

    f_sk = cm / "Skeleton_ConnMat.bin"
    edges = _read_bin(f_sk, np.uint32, 2).astype(np.int64)
    k = int(edges.max())  # the skeleton node count is implied by its connectivity
    edges = edges - 1
    if edges.min() < 0:
        raise JaxcathError(f"synthaorta: file {f_sk} has a zero index (expected one-based); download the dataset again")
    sk = _read_bin(folder / "SkeletonData" / f"SkeletonNodes_{case}.bin", np.float32, 3, k)
    sr = _read_bin(folder / "SkeletonData" / f"SkeletonRadii_{case}.bin", np.float32, 1, k)
    sk, sr = sk.astype(np.float64), sr.astype(np.float64)
    main, _ = main_skeleton_path(sk, sr, edges, name)

    if check:
        check_watertight(vertices, faces, name)
    return SynthAortaCase(
        name=name,
        vertices=vertices,
        faces=faces,
        skeleton=sk,
        skeleton_radii=sr,
        skeleton_edges=edges,
        main_nodes=main,
        main_path=sk[main],
        main_radius=sr[main],
        case=int(case),
        refinement=int(refinement),
    )
