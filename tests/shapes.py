"""Test shapes built from implicit functions: marching tetrahedra, branched thick-walled phantoms.

Helpers for the tests (not part of the package). :func:`marching_tets` turns a signed function
sampled on a grid into a closed, consistently wound triangle surface (manifold by construction:
every output edge lies on a face shared by two tetrahedra of the Kuhn split). The phantoms are
the class CathSim's are: a vessel modelled with its wall (inner lumen wall, outer wall, rims at
the open ends), with a side branch leaving at an oblique angle, plus the defects that 3-D printing
models carry (connector stubs glued onto a rim, fins at the branch junction).
"""

from __future__ import annotations

import itertools

import numpy as np

from jaxcath.meshes.geometry import signed_volume


def marching_tets(phi: np.ndarray, origin, h: float):
    """Surface ``phi = 0`` of a grid function (nx, ny, nz), outward (toward ``phi > 0``).

    Returns vertices (V, 3) float64 in the grid's units and faces (F, 3) int64.
    """
    nx, ny, nz = phi.shape
    idx = np.arange(phi.size).reshape(phi.shape)
    base = idx[:-1, :-1, :-1].ravel()
    off = lambda c: c[0] * ny * nz + c[1] * nz + c[2]  # noqa: E731
    tets = []
    for perm in itertools.permutations(range(3)):  # Kuhn split: 6 tets along the main diagonal
        steps = np.eye(3, dtype=int)[list(perm)]
        corners = [np.zeros(3, int), steps[0], steps[0] + steps[1], steps.sum(0)]
        tets.append([off(c) for c in corners])
    T = (base[:, None, None] + np.array(tets)[None]).reshape(-1, 4)
    val = phi.ravel()
    s = val[T] < 0
    n_in = s.sum(1)
    keep = (n_in > 0) & (n_in < 4)
    T, s, n_in = T[keep], s[keep], n_in[keep]
    order = np.argsort(~s, axis=1, kind="stable")  # inside corners first
    T = np.take_along_axis(T, order, axis=1)
    xyz = lambda i: np.asarray(origin, float) + h * np.stack(np.unravel_index(i, phi.shape), -1)  # noqa: E731

    key = lambda a, b: np.minimum(a, b) * val.size + np.maximum(a, b)  # noqa: E731
    tris, refs = [], []  # crossing keys (k, 3) per triangle; inside/outside reference points
    for k in (1, 2, 3):
        t = T[n_in == k]
        if not len(t):
            continue
        if k in (1, 3):
            o, rest = (t[:, 0], t[:, 1:]) if k == 1 else (t[:, 3], t[:, :3])
            tris.append(np.stack([key(o, rest[:, j]) for j in range(3)], 1))
            ref = (xyz(o), xyz(rest).mean(1))
            refs.append(ref if k == 1 else ref[::-1])
        else:
            a, b, c, d = t.T
            ac, ad, bd, bc = key(a, c), key(a, d), key(b, d), key(b, c)
            tris += [np.stack([ac, ad, bd], 1), np.stack([ac, bd, bc], 1)]
            ref = (xyz(t[:, :2]).mean(1), xyz(t[:, 2:]).mean(1))
            refs += [ref, ref]
    uniq, inv = np.unique(np.concatenate(tris), return_inverse=True)
    f = inv.reshape(-1, 3).astype(np.int64)
    a, b = uniq // val.size, uniq % val.size
    w = val[a] / (val[a] - val[b])
    verts = xyz(a) + w[:, None] * (xyz(b) - xyz(a))
    pin = np.concatenate([r[0] for r in refs])
    pout = np.concatenate([r[1] for r in refs])
    p = verts[f]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = np.einsum("ij,ij->i", n, pout - pin) < 0
    f[flip] = f[flip][:, ::-1]
    area = np.linalg.norm(n, axis=1)
    f = f[area > 1e-12 * h * h]
    used, f = np.unique(f, return_inverse=True)
    return verts[used], f.reshape(-1, 3).astype(np.int64)


def _seg_distance(x, a, b):
    """Distance (n,) from points (n, 3) to the segment a-b."""
    d = b - a
    t = np.clip((x - a) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(x - (a + t[:, None] * d), axis=1)


def branched_wall(r=10.0, rb=4.0, wall=2.0, length=160.0, z_branch=100.0, branch_deg=60.0, branch_len=45.0, h=0.8):
    """A thick-walled main tube (open at z = 0 and z = ``length``) with a thick-walled side
    branch leaving at ``branch_deg`` to the main axis, its end cut square; all in mm.

    Returns
    -------
    wall : (vertices, faces)
        The phantom as printed: inner and outer walls joined by rims at the three open ends.
    lumen_volume : float, mm^3
        Volume of the lumen it encloses (the lumen of the same implicit model, meshed on the same
        grid and capped flat at the three ends).
    branch_end : (3,) float, mm
        Centre of the branch's end.
    """
    u = np.array([np.sin(np.radians(branch_deg)), 0.0, np.cos(np.radians(branch_deg))])
    root = np.array([0.0, 0.0, z_branch])
    tip = root + branch_len * u
    pad = r + wall + 2 * h
    lo = np.array([-pad, -pad, -2 * h])
    hi = np.array([tip[0] + rb + wall + 2 * h, pad, max(length, tip[2] + rb + wall) + 2 * h])
    n = np.ceil((hi - lo) / h).astype(int) + 1
    g = lo + h * np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1).reshape(-1, 3)
    d_main = np.linalg.norm(g[:, :2], axis=1)
    d_br = _seg_distance(g, root, tip + 5.0 * u)  # the branch lumen runs out through its end
    cut_main = np.maximum(-g[:, 2], g[:, 2] - length)
    cut_br = (g - tip) @ u
    outer = np.minimum(
        np.maximum(d_main - (r + wall), cut_main), np.maximum(_seg_distance(g, root, tip) - (rb + wall), cut_br)
    )
    lumen_open = np.minimum(d_main - r, d_br - rb)
    solid = np.maximum(outer, -lumen_open)  # the wall: inside the outer surface, outside the lumen
    wall_mesh = marching_tets(solid.reshape(n), lo, h)
    lumen = np.maximum(outer, lumen_open)  # the lumen, cut flat where the model ends
    lv, lf = marching_tets(lumen.reshape(n), lo, h)
    vol = signed_volume(lv, lf)
    return wall_mesh, vol, tip


def rim_loop_sleeve(v, f, z0: float = 0.0, r_min: float = 0.0, depth: float = 8.0):
    """A connector stub glued onto a rim: a sleeve of faces hanging from the outer edge of the
    rim in the plane ``z = z0`` (sharing its edges, so each gets a third face).

    Returns the sleeve's vertices (appended after ``v``) and faces (indices into the joined list).
    """
    on = np.abs(v[:, 2] - z0) < 1e-9
    wall = ~on[f].all(1)  # faces not lying in the rim's plane
    e = np.concatenate([f[wall][:, [0, 1]], f[wall][:, [1, 2]], f[wall][:, [2, 0]]])
    e = np.unique(np.sort(e[on[e].all(1)], axis=1), axis=0)  # wall edges along the rim
    edges = e[np.linalg.norm(v[e].mean(1)[:, :2], axis=1) > r_min]  # the outer edge only
    ids = np.unique(edges)
    new = {int(i): len(v) + k for k, i in enumerate(ids)}
    nv = v[ids] - np.array([0.0, 0.0, depth])
    faces = []
    for a, b in edges:
        faces += [[a, b, new[int(b)]], [a, new[int(b)], new[int(a)]]]
    return nv, np.array(faces, np.int64)


def _sweep_rings(path, n_in, radius, sections):
    """Rings (n * sections, 3) of ``radius`` about a planar path (n, 3) in the x-z plane,
    angle 0 along the in-plane normals ``n_in`` (n, 3), angle 90 deg along +y."""
    th = 2 * np.pi * np.arange(sections) / sections
    y = np.array([0.0, 1.0, 0.0])
    return (
        path[:, None] + radius * (np.cos(th)[None, :, None] * n_in[:, None] + np.sin(th)[None, :, None] * y)
    ).reshape(-1, 3)


def _ring_strip(n: int, sections: int) -> np.ndarray:
    """Faces (2 (n - 1) sections, 3) joining n consecutive rings of ``sections`` vertices."""
    ids = np.arange(n * sections).reshape(n, sections)
    a, b = ids[:-1], np.roll(ids[:-1], -1, axis=1)
    c, d = np.roll(ids[1:], -1, axis=1), ids[1:]
    return np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])


def _outward(v, f):
    return f[:, ::-1].copy() if signed_volume(v, f) < 0 else f


def u_tube(radius=10.0, wall=None, leg=80.0, sections=48, step=2.0):
    """A U-shaped vessel whose two legs touch along the line x = 0 (the bend's axis radius equals
    the outer radius), so once coincident vertices merge each edge on that line has four faces.

    ``wall=None``: a lumen surface of ``radius`` with flat fan caps at the two leg ends (it
    touches itself). ``wall=t``: a thick-walled model, lumen radius ``radius - t`` inside an outer
    wall of ``radius``, joined by rims at the leg ends (its outer walls touch).

    Returns vertices (V, 3), faces (F, 3) and the exact lumen volume of the polygonal sweep
    (mm^3; Pappus: section area x axis length, less the bend's discretisation).
    """
    nz = int(round(leg / step)) + 1
    z = np.linspace(0.0, leg, nz)
    a = np.linspace(np.pi, 0.0, int(np.ceil(np.pi * radius / step)) + 1)[1:-1]
    path = np.vstack(
        [
            np.column_stack([-radius + 0 * z, 0 * z, z]),
            np.column_stack([radius * np.cos(a), 0 * a, leg + radius * np.sin(a)]),
            np.column_stack([radius + 0 * z, 0 * z, z[::-1]]),
        ]
    )
    n_in = np.vstack(
        [np.tile([1.0, 0, 0], (nz, 1)), -np.column_stack([np.cos(a), 0 * a, np.sin(a)]), np.tile([-1.0, 0, 0], (nz, 1))]
    )  # toward the bend's centre
    n = len(path)
    strip = _ring_strip(n, sections)
    ids = np.arange(n * sections).reshape(n, sections)
    r_lumen = radius if wall is None else radius - wall
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    volume = 0.5 * sections * r_lumen**2 * np.sin(2 * np.pi / sections) * length
    if wall is None:
        v = np.vstack([_sweep_rings(path, n_in, radius, sections), path[0], path[-1]])
        c0, c1 = len(v) - 2, len(v) - 1
        caps = [
            np.stack([np.full(sections, c0), np.roll(ids[0], -1), ids[0]], 1),
            np.stack([np.full(sections, c1), ids[-1], np.roll(ids[-1], -1)], 1),
        ]
        return v, _outward(v, np.concatenate([strip] + caps)), volume
    v = np.vstack([_sweep_rings(path, n_in, radius, sections), _sweep_rings(path, n_in, r_lumen, sections)])
    faces = [strip, strip[:, ::-1] + n * sections]
    for k, flip in ((0, False), (n - 1, True)):
        o, i = ids[k], ids[k] + n * sections
        rim = np.concatenate([np.stack([o, i, np.roll(i, -1)], 1), np.stack([o, np.roll(i, -1), np.roll(o, -1)], 1)])
        faces.append(rim[:, ::-1] if flip else rim)
    return v, _outward(v, np.concatenate(faces)), volume


def fin(v, f, near, height=3.0):
    """A fin left by a boolean: a single sheet of two triangles standing on the wall edge nearest
    to ``near`` (3,), sharing that edge (which then has three faces). Returns its new vertices
    and faces (indices into the joined list)."""
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    a, b = e[np.argmin(np.linalg.norm(v[e].mean(1) - near, axis=1))]
    p = v[f[np.flatnonzero((f == a).any(1) & (f == b).any(1))]]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]).sum(0)
    n /= np.linalg.norm(n)
    top = np.array([v[a] + height * n, v[b] + height * n])
    k = len(v)
    return top, np.array([[a, b, k + 1], [a, k + 1, k]], np.int64)
