"""A self-contained HTML report of one run: summary table, status and the paper's figures.

The PNGs are embedded as base64 data URIs and the style sheet is inline, so
``report.html`` can be mailed or archived on its own. All text from the summary is
escaped with :func:`html.escape`; only ``extra_sections`` bodies are inserted as given.
"""

from __future__ import annotations

import base64
import html
import numbers
from collections.abc import Mapping, Sequence
from pathlib import Path

from iap.analysis.plots import PAPER_FIGURES

#: Colour of the status badge for each run status (anything else is grey).
STATUS_COLOURS = {
    "converged": "#2e7d32",
    "not_converged": "#ef6c00",
    "diverged": "#c62828",
    "error": "#6a1b9a",
}
_UNKNOWN_COLOUR = "#616161"
_MISSING = "\u2014"  # em dash, shown for None

_CSS = """
body { font-family: sans-serif; margin: 2em auto; max-width: 60em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0; }
td, th { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
th { background: #f3f3f3; }
table table { margin: 0; }
.badge { color: #fff; padding: 0.2em 0.7em; border-radius: 0.8em; font-weight: bold; }
figure { margin: 1.5em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-style: italic; color: #444; }
"""


def write_report(
    out_dir: Path,
    summary: dict,
    plots: list[Path],
    *,
    title: str,
    extra_sections: Sequence[tuple[str, str]] = (),
) -> Path:
    """Write ``out_dir/report.html`` and return its path.

    ``plots`` are PNG files (captions name the paper figure each reproduces, see
    :data:`iap.analysis.plots.PAPER_FIGURES`); ``extra_sections`` are
    (heading, already-escaped HTML body) pairs appended at the end.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    status = str(summary.get("status", "unknown"))
    colour = STATUS_COLOURS.get(status, _UNKNOWN_COLOUR)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<p>Scenario: <b>{html.escape(_name(summary.get('scenario')))}</b>"
        f" &middot; Controller: <b>{html.escape(_name(summary.get('controller')))}</b>"
        f' &middot; Status: <span class="badge" style="background:{colour}">'
        f"{html.escape(status)}</span></p>",
        "<h2>Summary</h2>",
        _table(summary),
        "<h2>Figures</h2>",
    ]
    parts += [_figure(Path(p)) for p in plots]
    for heading, body in extra_sections:
        parts.append(f"<h2>{html.escape(heading)}</h2>\n{body}")
    parts.append("</body></html>\n")
    path = out_dir / "report.html"
    path.write_text("\n".join(parts), encoding="utf-8")
    return path


def _name(value: object) -> str:
    """A scenario/controller entry may be a name or a dict holding one under 'name'."""
    if isinstance(value, Mapping):
        value = value.get("name")
    return _MISSING if value is None else str(value)


def _cell(value: object) -> str:
    """HTML for one summary value: sub-table for mappings, 4 significant digits for floats."""
    if isinstance(value, Mapping):
        return _table(value)
    if value is None:
        return _MISSING
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return f"{float(value):.4g}"
    if isinstance(value, list | tuple):
        return ", ".join(_cell(v) for v in value) if value else "[]"
    return html.escape(str(value))


def _table(mapping: Mapping) -> str:
    rows = "".join(
        f"<tr><th>{html.escape(str(k))}</th><td>{_cell(v)}</td></tr>" for k, v in mapping.items()
    )
    return f"<table>{rows}</table>"


def _figure(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    caption = PAPER_FIGURES.get(path.name, path.name)
    return (
        f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(path.name)}">'
        f"<figcaption>{html.escape(caption)}</figcaption></figure>"
    )
