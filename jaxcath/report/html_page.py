"""The HTML pieces the reports are made of: the style sheet, escaping, numbers, tables, a
plotly figure's ``<div>`` and the whole self-contained page (plotly.js inlined in its head).

Apart from :mod:`.html`, which fills them with a run's or a cohort's content.
"""

from __future__ import annotations

import html

import numpy as np

from .notes import versions

_CSS = (
    "body{font-family:system-ui,-apple-system,'Segoe UI',Helvetica,Arial,sans-serif;margin:1.5em auto;"
    "max-width:1300px;padding:0 1em;color:#222}h1{font-size:1.5em;margin-bottom:.2em}"
    "h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ddd}h3{font-size:1em;margin-bottom:.3em}"
    "table{border-collapse:collapse;font-size:.9em}th,td{padding:.25em .6em;border-bottom:1px solid #eee;"
    "text-align:right}th{background:#f5f5f5}td.l,th.l{text-align:left}.sub{color:#555}.warn{color:#a00}"
    ".pick{background:#eef7ee}footer{margin-top:2.5em;padding-top:.6em;border-top:1px solid #ddd;color:#555;"
    "font-size:.85em}ul{margin-top:.3em}"
)


def _esc(x) -> str:
    return html.escape(str(x), quote=True)


def _num(x, fmt: str = ".4g") -> str:
    """A number as a table cell; an en dash where it is not finite."""
    return format(float(x), fmt) if np.isfinite(x) else "\u2013"


def _table(columns: list[str], rows: list[list], table_id: str = "", row_class=None) -> str:
    """An HTML table; the first ``left`` columns are text (left aligned), cells are escaped."""
    left = {
        k
        for k, c in enumerate(columns)
        if c in ("name", "status", "patient", "source", "best", "note", "what", "family", "lengths (mm)", "stage")
    }
    head = "".join(
        f'<th class="l">{_esc(c)}</th>' if k in left else f"<th>{_esc(c)}</th>" for k, c in enumerate(columns)
    )
    body = []
    for n, r in enumerate(rows):
        cls = f' class="{row_class(n)}"' if row_class and row_class(n) else ""
        cells = "".join(
            f'<td class="l">{_esc(v)}</td>' if k in left else f"<td>{_esc(v)}</td>" for k, v in enumerate(r)
        )
        body.append(f"<tr{cls}>{cells}</tr>")
    tid = f' id="{table_id}"' if table_id else ""
    return f"<table{tid}><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _figure_html(fig, div_id: str) -> str:
    """A figure's ``<div>`` and its script (plotly.js itself is in the page's head)."""
    import plotly.io as pio

    return pio.to_html(
        fig, include_plotlyjs=False, full_html=False, div_id=div_id, config={"displaylogo": False, "responsive": True}
    )


def _page(title: str, parts: list[str]) -> str:
    """The whole page: plotly.js inline in the head (``include_plotlyjs="inline"``), then ``parts``."""
    from plotly.offline import get_plotlyjs  # heavy: imported when a page is written

    footer = (
        f"<footer>jaxcath {_esc(versions().get('jaxcath', ''))}: research use only, not for clinical "
        "decisions. This file is self-contained and works offline (plotly.js is embedded).</footer>"
    )
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{_esc(title)}</title>\n<style>{_CSS}</style>\n"
        "<script>window.PlotlyConfig = {MathJaxConfig: 'local'};</script>\n"
        f"<script>{get_plotlyjs()}</script>\n</head>\n<body>\n" + "\n".join(parts) + f"\n{footer}\n</body>\n</html>\n"
    )
