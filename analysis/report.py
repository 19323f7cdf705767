"""Self-contained HTML + JSON reports, shared by every command that reports."""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np


def to_jsonable(value):
    """numpy scalars/arrays and tuples -> plain JSON types; non-finite floats -> None."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if np.isfinite(value) else None
    return value


def figure_to_png(figure) -> bytes:
    """The figure as PNG bytes; the figure is closed."""
    import matplotlib.pyplot as plt  # here, so that to_jsonable stays light (modelfirst list)

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(figure)
    return buffer.getvalue()


def _table(rows: dict) -> str:
    cells = "".join(
        f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(_fmt(v))}</td></tr>"
        for k, v in rows.items()
    )
    return f"<table>{cells}</table>"


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return json.dumps(value) if isinstance(value, list | dict) else str(value)


STYLE = """
body{font-family:system-ui,sans-serif;max-width:60em;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}th,td{border:1px solid #ccc;padding:.25em .6em}
th{text-align:left;background:#f4f4f4}figure{margin:1em 0}img{max-width:100%}
figcaption{color:#555;font-size:.9em}pre{background:#f7f7f7;padding:1em;overflow:auto}
"""


def write_report(
    out_dir, payload: dict, figures: dict | None = None, replay_html: str | None = None
):
    """Write ``report.html``, ``result.json`` and, if given, ``replay.html`` in ``out_dir``.

    ``payload`` is the JSON object the command prints with ``--json``; its
    ``scenario``, ``description``, ``parameters`` and ``metrics`` are shown as
    tables; ``figures`` (caption -> matplotlib Figure) are embedded as PNG so
    the page opens offline. Returns the path of ``report.html``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    payload = to_jsonable(payload)
    (out / "result.json").write_text(json.dumps(payload, indent=2))
    parts = [f"<h1>{html.escape(str(payload.get('scenario', 'report')))}</h1>"]
    if payload.get("description"):
        parts.append(f"<p>{html.escape(payload['description'])}</p>")
    skip = {"scenario", "description", "report"}
    summary = {
        k: v
        for k, v in payload.items()
        if k not in skip and (v is None or isinstance(v, bool | int | float | str))
    }
    if summary:
        parts += ["<h2>Summary</h2>", _table(summary)]
    for key in ("metrics", "margins", "step", "parameters"):
        if payload.get(key):
            parts += [f"<h2>{key.capitalize()}</h2>", _table(payload[key])]
    if replay_html is not None:
        (out / "replay.html").write_text(replay_html)
        parts.append('<p><a href="replay.html">Meshcat replay (standalone HTML)</a></p>')
    for caption, figure in (figures or {}).items():
        data = base64.b64encode(figure_to_png(figure)).decode()
        parts.append(
            f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )
    parts.append(f"<h2>JSON</h2><pre>{html.escape(json.dumps(payload, indent=2))}</pre>")
    page = (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>"
        f"{html.escape(str(payload.get('scenario', 'report')))}</title><style>{STYLE}</style>"
        f"</head><body>{''.join(parts)}</body></html>"
    )
    path = out / "report.html"
    path.write_text(page)
    return path
