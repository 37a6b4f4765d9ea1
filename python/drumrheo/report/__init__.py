"""What the analysis hands to people: the results directory (`results`), figures 1–8
(`figures`), report.html (`html`), and `render_figures`, which writes the last two (`render`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from drumrheo._lazy import lazy_getattr

if TYPE_CHECKING:
    from drumrheo.report.render import render_figures
    from drumrheo.report.results import Results, load_results

# Imported on first use (PEP 562), so that importing one module of the package never runs the
# others: the package itself imports nothing (tests/test_imports.py).
_EXPORTS = {
    "Results": "drumrheo.report.results",
    "load_results": "drumrheo.report.results",
    "render_figures": "drumrheo.report.render",
}

__all__ = [
    "Results",
    "load_results",
    "render_figures",
]


__getattr__ = lazy_getattr(__name__, _EXPORTS)
