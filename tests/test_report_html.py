"""report.html and cohort_report.html: self-contained pages (nothing loaded from the network) that
a real browser renders with no error: the tables, the charts and the WebGL 3-D view."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
import time
from html.parser import HTMLParser
from types import SimpleNamespace

import numpy as np
import pytest

from jaxcath.report.html import (
    COHORT_REPORT_NAME,
    REPORT_NAME,
    TABLE_ROWS,
    problem_bending,
    top_rows,
    write_cohort_report,
    write_report,
)
from jaxcath.study.cohort import cohort_table

CHROMIUM = shutil.which("chromium")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install chromium); the page is not rendered"
)

#: What makes a browser fetch: these attributes of any element (a link's href is only followed on a click).
_LOADING = {"src", "srcset", "data", "poster", "background"}


class _Loads(HTMLParser):
    """Every URL an element of the page would load (not the text inside scripts: the parser keeps
    a script's content as data, so plotly.js's own URL strings in comments are not elements)."""

    def __init__(self):
        super().__init__()
        self.urls: list[str] = []
        self._style = False

    def handle_starttag(self, tag, attrs):
        for k, v in attrs:
            if v and (k in _LOADING or (tag == "link" and k == "href") or (tag == "meta" and "url=" in v.lower())):
                self.urls.append(v)
            if k == "style" and v:
                self.urls += re.findall(r"url\(\s*['\"]?([^)'\"]+)", v)
        self._style = tag == "style"

    def handle_endtag(self, tag):
        self._style = False

    def handle_data(self, data):
        if self._style:
            self.urls += re.findall(r"url\(\s*['\"]?([^)'\"]+)", data) + re.findall(r"@import\s+['\"]([^'\"]+)", data)


def remote_loads(text: str) -> list[str]:
    """The URLs of the page that are not local (http, https, protocol-relative)."""
    p = _Loads()
    p.feed(text)
    return [u for u in p.urls if re.match(r"\s*(https?:)?//", u, re.I)]


def test_remote_loads_finds_what_a_browser_would_fetch():
    page = (
        '<html><head><script src="https://cdn.plot.ly/plotly.js"></script><link rel="stylesheet" '
        'href="//fonts.example/x.css"><style>@import "http://a/b.css"; body{background:url(https://c/d.png)}'
        '</style><script>// see https://plotly.com, and "<script src=https://x>"</script></head><body>'
        '<img src="data:image/png;base64,AAAA"><a href="https://example.org">a link</a></body></html>'
    )
    assert sorted(remote_loads(page)) == [
        "//fonts.example/x.css",
        "http://a/b.css",
        "https://c/d.png",
        "https://cdn.plot.ly/plotly.js",
    ]


def test_run_folder_has_a_self_contained_report(small_run):
    path = small_run.folder / REPORT_NAME
    assert path.is_file()
    text = path.read_text(encoding="utf-8")
    assert remote_loads(text) == []
    assert "<script src" not in text.split("<script>", 1)[0]  # plotly.js inline, in the first script
    r = small_run.result
    assert str(r.batch.names[r.scores.order[0]]) in text and "research use only" in text
    assert 3e6 < path.stat().st_size < 8e6  # plotly.js (~4.8 MB) and the data of a small run
    manifest = json.loads((small_run.folder / "manifest.json").read_text())
    assert REPORT_NAME in manifest["files"] and manifest["timings_s"]["report"] > 0


def test_score_weights_not_summing_to_one_are_noted_in_the_manifest_and_the_report(small_run, tmp_path):
    """Issue 22, finding 9: eq. (11) is kept as written; alpha + beta != 1 is a note."""
    import dataclasses

    from jaxcath.output.rundir import write_run

    r = small_run.result
    ok = json.loads((small_run.folder / "manifest.json").read_text())
    assert ok["score"] == {"alpha": 0.7, "beta": 0.3, "sum": 1.0}
    cfg = dataclasses.replace(r.cfg, score=dataclasses.replace(r.cfg.score, alpha=0.7, beta=0.5))
    folder = write_run(dataclasses.replace(r, cfg=cfg), tmp_path, "w", figures=True)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["score"]["sum"] == 1.2 and "not normalised" in manifest["score"]["note"]
    assert cfg.score.note in (folder / REPORT_NAME).read_text(encoding="utf-8")
    assert "not normalised" not in (small_run.folder / REPORT_NAME).read_text(encoding="utf-8")


def test_report_table_is_in_plain_units(small_run):
    r = small_run.result
    s, C = r.scores, len(r.batch.names)
    rows = top_rows(r)
    assert len(rows) == min(TABLE_ROWS, C)
    assert [x["name"] for x in rows] == [str(r.batch.names[i]) for i in s.order[:TABLE_ROWS]]
    for x, i in zip(rows, s.order):
        assert x["theta_deg"] == pytest.approx(np.degrees(s.theta[i]))
        assert x["d_p_mm"] == pytest.approx(s.d_p[i])
        assert x["outside"] == int(r.n_outside[r.c == i].sum())
        if s.ranked[i]:
            assert x["status"] == "ranked" and x["rank"] == int(s.rank[i])
        else:
            assert x["status"].startswith("not ranked") and x["rank"] is None
    # bending at a problem: max_k |w_k| L_k, the largest of which is theta
    bend = problem_bending(r)
    i = int(s.order[0])
    assert bend[r.c == i].max() == pytest.approx(s.theta[i], rel=1e-4)


def test_write_report_again_gives_the_same_page(small_run, tmp_path):
    """Fixed element ids and no time stamp: the same result gives the same bytes."""
    t0 = time.perf_counter()
    a = write_report(small_run.result, tmp_path).read_bytes()
    took = time.perf_counter() - t0
    b = write_report(small_run.result, tmp_path).read_bytes()
    assert a == b
    print(f"write_report: {took:.2f} s, {len(a) / 1e6:.2f} MB")


def test_score_chart_of_a_large_sweep_shows_the_best_40_and_a_box_per_family():
    from jaxcath.report.html_figures import _score_figure

    C = 200
    rng = np.random.default_rng(0)
    score = rng.uniform(0.1, 1.0, C)
    score[:5] = np.nan
    ranked = np.isfinite(score)
    rank = np.empty(C, int)
    order = np.lexsort((np.where(ranked, score, np.inf),))
    rank[order] = np.arange(1, C + 1)
    scores = SimpleNamespace(score=score, ranked=ranked, rank=rank, order=order, d_p=score, theta=score)
    batch = SimpleNamespace(names=np.array([f"c{i}" for i in range(C)]), family=1 + (np.arange(C) % 2))
    fig = _score_figure(SimpleNamespace(batch=batch, scores=scores))
    bars = [t for t in fig.data if t.type == "bar"]
    assert sum(len(t.x) for t in bars) == 40 and sum(t.type == "box" for t in fig.data) == 2
    assert "5 not ranked" in fig.layout.title.text


#: Put first in the test copy's head: records page errors, console.error calls, failed loads
#: and any resource fetched from other than file:, data: or blob: into <pre id="test-errors">.
_HOOK = """<script>(function(){var errs=[];function rec(m){errs.push(String(m));}
window.addEventListener('error',function(e){rec('error: '+(e.message||e.type)+' '+(e.filename||
 (e.target&&(e.target.src||e.target.href))||''));},true);
window.addEventListener('unhandledrejection',function(e){rec('unhandled rejection: '+e.reason);});
var ce=console.error;console.error=function(){rec('console.error: '+Array.prototype.join.call(arguments,' '));
 return ce.apply(console,arguments);};
document.addEventListener('DOMContentLoaded',function(){setTimeout(function(){
 performance.getEntriesByType('resource').forEach(function(x){if(!/^(file|data|blob):/.test(x.name))
 rec('fetched: '+x.name);});
 var p=document.createElement('pre');p.id='test-errors';p.textContent=JSON.stringify(errs);
 document.body.appendChild(p);},3000);});})();</script>"""


def render(page, tmp_path, screenshot=None, budget_ms=10000):
    """The DOM of ``page`` after headless Chromium ran it offline (every host name unresolvable),
    without its scripts; the errors the hook recorded; Chromium's stderr."""
    copy = tmp_path / f"test-{page.name}"
    text = page.read_text(encoding="utf-8")
    assert "<head>" in text
    copy.write_text(text.replace("<head>", "<head>\n" + _HOOK, 1), encoding="utf-8")
    cmd = [
        CHROMIUM,
        "--headless=new",
        "--disable-gpu",
        "--no-sandbox",
        "--enable-unsafe-swiftshader",
        "--no-first-run",
        "--disable-extensions",
        "--host-resolver-rules=MAP * ~NOTFOUND",
        f"--user-data-dir={tmp_path / 'chromium-profile'}",
        f"--virtual-time-budget={budget_ms}",
        "--enable-logging=stderr",
        "--v=0",
        "--window-size=1400,1800",
        "--dump-dom",
    ]
    if screenshot:
        cmd.append(f"--screenshot={screenshot}")
    p = subprocess.run(cmd + [copy.as_uri()], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    dom = re.sub(r"<script\b.*?</script>", "", p.stdout, flags=re.S | re.I)
    m = re.search(r'<pre id="test-errors">(.*?)</pre>', dom, re.S)
    assert m, "the page's scripts did not run to the end (no error record in the DOM)"
    import html

    return dom, json.loads(html.unescape(m.group(1))), p.stderr


def _uncaught(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if "CONSOLE" in ln and "Uncaught" in ln]


@needs_chromium
def test_report_renders_in_a_browser_offline_with_no_errors(small_run, tmp_path):
    shot = tmp_path / "report.png"
    dom, errors, stderr = render(small_run.folder / REPORT_NAME, tmp_path, screenshot=shot)
    assert errors == [] and _uncaught(stderr) == []
    for div in ("score-chart", "aorta-3d", "profiles"):  # each drawn by plotly.js
        assert re.search(rf'<div id="{div}" class="[^"]*js-plotly-plot', dom), div
    assert 'class="gl-container"' in dom and 'id="scene"' in dom  # the WebGL 3-D view
    assert "WebGL is not supported" not in dom
    assert "slider" in dom  # the position slider
    rows = re.search(r'<table id="top-table">.*?<tbody>(.*?)</tbody>', dom, re.S).group(1)
    r = small_run.result
    names = [str(r.batch.names[i]) for i in r.scores.order[:TABLE_ROWS]]
    assert rows.count("<tr>") == len(names) and all(f">{n}<" in rows for n in names)
    assert shot.is_file() and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000


def _twins(result, n: int):
    """``n`` patients that are copies of one result under other names (as a cohort of one aorta)."""
    return [
        dataclasses.replace(
            result, aorta=dataclasses.replace(result.aorta, name=f"twin-{k}", notes=(f"note of twin {k}",))
        )
        for k in range(n)
    ]


def test_cohort_report_names_the_pick(small_run, tmp_path):
    results = _twins(small_run.result, 2)
    t = cohort_table(results)
    path = write_cohort_report(results, t, tmp_path)
    assert path == tmp_path / COHORT_REPORT_NAME and path.is_file()
    text = path.read_text(encoding="utf-8")
    assert remote_loads(text) == [] and "research use only" in text
    pick = re.search(r'<p id="pick"[^>]*>(.*?)</p>', text, re.S).group(1)
    assert t.pick >= 0 and f"Pick: {t.names[t.pick]}" in pick
    assert "note of twin 0" in text and "note of twin 1" in text
    assert '"type":"box"' not in text  # two patients: a marker each


def test_cohort_report_of_many_patients_draws_a_box_per_configuration(small_run, tmp_path):
    results = _twins(small_run.result, 11)
    text = write_cohort_report(results, cohort_table(results), tmp_path).read_text(encoding="utf-8")
    assert '"type":"box"' in text and "twin-10" in text


@needs_chromium
def test_cohort_report_renders_in_a_browser(small_run, tmp_path):
    results = _twins(small_run.result, 2)
    t = cohort_table(results)
    dom, errors, stderr = render(write_cohort_report(results, t, tmp_path), tmp_path, budget_ms=5000)
    assert errors == [] and _uncaught(stderr) == []
    assert re.search(r'<div id="cohort-chart" class="[^"]*js-plotly-plot', dom)
    assert f"Pick: {t.names[t.pick]}" in dom
