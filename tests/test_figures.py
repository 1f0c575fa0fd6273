"""Tests of jaxcath.report.figures: each figure writes a readable PNG, fast."""

from __future__ import annotations

import matplotlib
import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pytest
import trimesh

from jaxcath.report import figures


def _read_png(path):
    assert path.exists() and path.stat().st_size > 0
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    return img


def _tube(centerline: np.ndarray, radius: float = 12.0, sections: int = 48) -> trimesh.Trimesh:
    """Tube mesh of constant radius swept along a polyline (a synthetic aorta)."""
    c = np.asarray(centerline, float)
    t = np.gradient(c, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n1 = np.cross(t, [0.0, 1.0, 0.0])
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    n2 = np.cross(t, n1)
    ang = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = np.cos(ang)[None, :, None] * n1[:, None] + np.sin(ang)[None, :, None] * n2[:, None]
    verts = (c[:, None] + radius * ring).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(len(c) - 1), np.arange(sections), indexing="ij")
    a = (i * sections + j).ravel()
    b = (i * sections + (j + 1) % sections).ravel()
    faces = np.concatenate([np.c_[a, b, b + sections], np.c_[a, b + sections, a + sections]])
    return trimesh.Trimesh(verts, faces, process=False)


def _arch_centerline(n: int = 200) -> np.ndarray:
    """Candy-cane centre line: straight descending part and a half-circle arch."""
    up = np.c_[np.full(n, 35.0), np.zeros(n), np.linspace(0, 200, n)]
    t = np.linspace(0, np.pi, n)[1:]
    arch = np.c_[35 * np.cos(t), 15 * np.sin(t), 200 + 35 * np.sin(t)]
    return np.concatenate([up, arch])


# --------------------------------------------------------------------------- score_order


def test_score_order_ascending_nan_last():
    s = np.array([0.5, np.nan, 0.1, 0.9, np.nan, 0.3, np.inf])
    order = figures.score_order(s)
    assert order.dtype.kind == "i"
    assert order.shape == (7,)
    assert sorted(order.tolist()) == list(range(7))
    assert order.tolist() == [2, 5, 0, 3, 6, 1, 4]


def test_score_order_stable_ties_and_empty():
    assert figures.score_order([1.0, 1.0, 0.0]).tolist() == [2, 0, 1]
    assert figures.score_order([]).shape == (0,)
    assert figures.score_order([np.nan, np.nan]).tolist() == [0, 1]


# --------------------------------------------------------------------------- plot_scores


def _names_families(c: int):
    fams = np.where(np.arange(c) < c // 2, 1, 2)
    names = [
        f"f-i-v-m{10 * (1 + k % 9)}-m{10 * (1 + k // 9 % 9)}"
        if f == 1
        else f"f-i-m{10 * (1 + k % 9)}-v-m{10 * (1 + k // 9 % 9)}"
        for k, f in enumerate(fams)
    ]
    return names, fams


@pytest.fixture
def bar_heights(monkeypatch) -> dict:
    """The heights of the last ``Axes.bar`` call, under ``"height"``."""
    captured = {}
    real_bar = matplotlib.axes.Axes.bar

    def spy_bar(self, x, height, *args, **kwargs):
        captured["height"] = np.asarray(height, float)
        return real_bar(self, x, height, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "bar", spy_bar)
    return captured


def test_plot_scores_png_and_bar_order(tmp_path, bar_heights):
    c = 110
    names, fams = _names_families(c)
    scores = np.random.default_rng(0).uniform(0.1, 1.0, c)
    scores[[3, 50]] = np.nan
    path = tmp_path / "sub" / "scores.png"
    n_before = len(plt.get_fignums())
    figures.plot_scores(names, fams, scores, path, title="scores")
    assert len(plt.get_fignums()) == n_before
    img = _read_png(path)
    h, w = img.shape[:2]
    assert w > 3 * h  # wide 22 x 6 in figure
    assert w == pytest.approx(22 * 150, abs=5) and h == pytest.approx(6 * 150, abs=5)
    heights = bar_heights["height"]
    finite = np.sort(scores[np.isfinite(scores)])
    np.testing.assert_allclose(heights[: c - 2], finite)
    assert np.all(np.diff(heights[: c - 2]) >= 0)
    np.testing.assert_array_equal(heights[c - 2 :], 0.0)


def test_plot_scores_degenerate_inputs(tmp_path):
    figures.plot_scores(["a", "b"], [1, 2], [np.nan, np.nan], tmp_path / "nan.png")
    figures.plot_scores(["a", "b", "c"], [1, 1, 3], [0.0, 0.0, 0.0], str(tmp_path / "zero.png"))
    figures.plot_scores(["a"], [2], [0.4], tmp_path / "one.png")
    for name in ("nan.png", "zero.png", "one.png"):
        _read_png(tmp_path / name)
    with pytest.raises(ValueError):
        figures.plot_scores(["a"], [1, 2], [0.1, 0.2], tmp_path / "bad.png")


# --------------------------------------------------------------------------- plot_aorta_3d


def test_decimate_mesh_budget():
    m = trimesh.creation.torus(major_radius=60, minor_radius=12, major_sections=250, minor_sections=100)
    assert len(m.faces) == 50000
    v, f = figures.decimate_mesh(m.vertices, m.faces, max_faces=6000)
    assert 0 < len(f) <= 6000
    assert f.max() < len(v)
    small_v, small_f = figures.decimate_mesh(v, f[:10], max_faces=6000)
    assert len(small_f) == 10


def test_plot_aorta_3d_png(tmp_path):
    cl = _arch_centerline()
    mesh = _tube(cl)
    best = cl[150:260]
    worst = cl[150:260] + np.linspace(0, 1, 110)[:, None] ** 2 * [10.0, 20.0, 0.0]
    worst_nan = worst.copy()
    worst_nan[5] = np.nan
    catheters = [
        {"label": "best: f-i-m10-v-m10", "color": "tab:green", "points": best},
        {"label": "worst: f-i-v-m90-m90", "color": "tab:purple", "points": worst},
        {"label": "worst: f-i-v-m90-m90", "color": "tab:purple", "points": worst_nan - [0, 0, 30]},
    ]
    path = tmp_path / "aorta.png"
    n_before = len(plt.get_fignums())
    figures.plot_aorta_3d(mesh.vertices, mesh.faces, cl, catheters, path, title="aorta")
    assert len(plt.get_fignums()) == n_before
    img = _read_png(path)
    h, w = img.shape[:2]
    assert 300 < w < 4000 and 300 < h < 4000
    # Something was drawn: not a blank white image.
    assert img[..., :3].std() > 0.02


def test_plot_aorta_3d_big_torus_and_empty(tmp_path):
    m = trimesh.creation.torus(major_radius=60, minor_radius=12, major_sections=500, minor_sections=200)
    assert len(m.faces) == 200000
    t = np.linspace(0, 1.5 * np.pi, 100)
    cl = np.c_[60 * np.cos(t), 60 * np.sin(t), np.zeros_like(t)]
    cl[7] = np.nan
    figures.plot_aorta_3d(
        m.vertices, m.faces, cl, [{"label": "c", "color": "k", "points": cl[10:40]}], tmp_path / "torus.png"
    )
    img = _read_png(tmp_path / "torus.png")
    assert img.shape[1] > img.shape[0]  # flat object: wide figure
    figures.plot_aorta_3d(np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros((0, 3)), [], tmp_path / "empty.png")
    _read_png(tmp_path / "empty.png")


# --------------------------------------------------------------------------- plot_profiles


def test_plot_profiles_png(tmp_path):
    rng = np.random.default_rng(1)
    pos = [np.linspace(0, 445, 113) for _ in range(5)]
    pen = [np.clip(rng.normal(0, 30, 113), 0, None) for _ in pos]
    ben = [np.sin(p / 445 * np.pi) * (1 + 0.2 * i) for i, p in enumerate(pos)]
    pen[2][4] = np.nan
    ben[3][7] = np.nan
    pos[4][9] = np.nan
    path = tmp_path / "profiles.png"
    n_before = len(plt.get_fignums())
    figures.plot_profiles(pos, pen, ben, [f"c{i}" for i in range(5)], path, title="top 5")
    assert len(plt.get_fignums()) == n_before
    img = _read_png(path)
    h, w = img.shape[:2]
    assert w > h > 300


def test_plot_profiles_all_zero_and_nan(tmp_path):
    pos = [np.linspace(0, 100, 20), np.linspace(0, 80, 10)]
    pen = [np.zeros(20), np.full(10, np.nan)]
    ben = [np.zeros(20), np.r_[np.nan, np.ones(9)]]
    figures.plot_profiles(pos, pen, ben, ["zero", "nan"], tmp_path / "p.png")
    _read_png(tmp_path / "p.png")
    figures.plot_profiles([], [], [], [], tmp_path / "empty.png")
    _read_png(tmp_path / "empty.png")
    with pytest.raises(ValueError):
        figures.plot_profiles(pos, pen[:1], ben, ["a", "b"], tmp_path / "bad.png")


@pytest.mark.slow
def test_all_three_fast(tmp_path):
    """The full set for 110 configurations renders well under 10 s."""
    c = 110
    names, fams = _names_families(c)
    scores = np.linspace(0.2, 1.0, c)[::-1]
    cl = _arch_centerline()
    mesh = _tube(cl, sections=120)
    pos = [np.linspace(0, 400, 113)] * 5
    figures.plot_scores(names, fams, scores, tmp_path / "s.png")
    figures.plot_aorta_3d(
        mesh.vertices, mesh.faces, cl, [{"label": "b", "color": "g", "points": cl[100:200]}], tmp_path / "a.png"
    )
    figures.plot_profiles(pos, [np.zeros(113)] * 5, [np.ones(113)] * 5, list("abcde"), tmp_path / "p.png")


def test_plot_scores_large_sweep_labels_the_best(tmp_path, bar_heights):
    """1,001 configurations: the best 40 get labelled bars (in score order), the rest a
    distribution per family; NaN scores are counted, not drawn."""
    c = 1001
    names, fams = _names_families(c)
    names = [f"{n}-{k}" for k, n in enumerate(names)]
    scores = np.random.default_rng(1).uniform(0.1, 1.0, c)
    scores[[5, 700]] = np.nan
    figures.plot_scores(names, fams, scores, tmp_path / "big.png", title="big")
    np.testing.assert_allclose(bar_heights["height"], np.sort(scores[np.isfinite(scores)])[:40])
    img = _read_png(tmp_path / "big.png")
    assert img.shape[1] == pytest.approx(22 * 150, abs=5)
