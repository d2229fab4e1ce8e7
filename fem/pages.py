"""HTML reports: one templating library (Jinja2), one base template, one way to embed a figure.

Every page the toolkit writes (the demo's plans, the sensitivity report, the comparison report) extends
``fem/templates/base.html``; values are HTML-escaped by the templates (``autoescape``), and only tables that
pandas renders come in as markup. Figures are embedded as PNG data URIs, so a page is one file that opens
offline.

>>> "<b>" in render("base.html", title="a <b> title", version="")
False
"""

from __future__ import annotations

import base64
import io
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

from fem.io import atomic_write_text


@lru_cache(maxsize=1)
def _environment():  # noqa: ANN202 - a jinja2.Environment
    import jinja2

    return jinja2.Environment(loader=jinja2.PackageLoader("fem", "templates"), autoescape=jinja2.select_autoescape(["html"]),
                              undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)


def render(template: str, **context: Any) -> str:
    """``template`` (a file in ``fem/templates``) rendered with ``context``; a missing value is an error."""
    context.setdefault("version", "")
    return _environment().get_template(template).render(**context)


def write_page(path: str | os.PathLike[str], template: str, **context: Any) -> Path:
    """Render ``template`` and write it to ``path`` atomically."""
    return atomic_write_text(path, render(template, **context))


def figure_uri(fig: Any, dpi: int = 120) -> str:
    """A matplotlib figure as a ``data:image/png;base64,...`` URI (its whitespace trimmed)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()
