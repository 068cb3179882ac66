"""Build a report directory: every figure as PNG, one PDF of all figures, claims.json, index.html."""

from __future__ import annotations

import base64
import io
import json
import math
from dataclasses import asdict
from pathlib import Path

from matplotlib.backends.backend_pdf import PdfPages

from .claims import evaluate, load_claims
from .ensemble import evaluate_ensemble
from .figures import FIGURES, build_figures
from .html import render
from .labdata import read_lab_csv
from .load import load_programme


def build_report(directory, lab_files=(), out=None, dpi: int = 110, programme=None) -> Path:
    """Read ``directory`` (and lab CSVs), write the report into ``out`` (default ``directory/report``).

    Returns the path of ``index.html``. Raises :class:`~dem_lab.reports.labdata.LabDataError` for a
    malformed lab CSV. ``programme``: the directory already read by ``load.load_programme``.
    """
    prog = programme if programme is not None else load_programme(directory)
    names = [Path(f).name for f in lab_files]
    lab_tests = {(n if names.count(n) == 1 else str(f)): read_lab_csv(f) for n, f in zip(names, lab_files, strict=True)}
    lab_all = [t for ts in lab_tests.values() for t in ts]
    out = Path(out) if out is not None else Path(directory) / "report"
    out.mkdir(parents=True, exist_ok=True)

    figs = build_figures(prog.tests, lab_all)
    rendered = {}
    with PdfPages(out / "figures.pdf") as pdf:
        for name, fig in figs.items():
            caption = FIGURES[name][1]
            if isinstance(fig, str):
                rendered[name] = (caption, None, fig)
                continue
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=dpi)
            (out / f"{name}.png").write_bytes(buf.getvalue())
            pdf.savefig(fig)
            rendered[name] = (caption, f"{name}.png", base64.b64encode(buf.getvalue()).decode("ascii"))

    claims = load_claims()
    dem = evaluate_ensemble(claims, prog.tests)
    lab = {name: evaluate(claims, ts) for name, ts in lab_tests.items()}
    (out / "claims.json").write_text(json.dumps(_finite(
        {"claims": [asdict(c) for c in claims], "dem": {k: asdict(v) for k, v in dem.items()},
         "lab": {n: {k: asdict(v) for k, v in r.items()} for n, r in lab.items()},
         "synthetic_lab_files": [n for n, ts in lab_tests.items() if any(t.synthetic for t in ts)],
         "figures_not_run": {n: r[2] for n, r in rendered.items() if r[1] is None}}), indent=1))
    page = out / "index.html"
    page.write_text(render(prog, claims, dem, lab, lab_tests, rendered), encoding="utf-8")
    return page


def _finite(obj):
    """``obj`` with NaN and infinities as ``None``: claims.json is strict JSON."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
