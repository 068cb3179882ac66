"""Render the self-contained HTML report: figures embedded as base64 PNG, so the page opens offline."""

from __future__ import annotations

import html
import re
from datetime import UTC, datetime

from .claims import FAILS, HOLDS, NOT_RUN, Claim, Verdict
from .ensemble import INCONCLUSIVE, EnsembleVerdict
from .load import Programme
from .records import Test

KAOLIN = (
    "The seed paper ships no digitized Kaolin-clay data: its Figs 3-5 are pictures. The laboratory observations "
    "of its section 4.1 are therefore the baseline here, qualitatively: triaxial tests on compacted Kaolin clay "
    "(dry density about 1.15 g/cm<sup>3</sup>, void ratio about 1.35, degree of saturation about 50 %) in a "
    "suction-controlled cell (axis translation), isotropically compressed at matric suction s = 147 kPa and "
    "wetted by reducing s from 147 to 0 kPa, and sheared at constant mean net stress p = 196 kPa. The claims "
    "marked <i>Sec. 4.1</i> below are those observations, scored on the DEM results. Measured laboratory data "
    "can be added with <code>--lab FILE</code> (schema: <code>docs/lab_csv.md</code>); they are overlaid on "
    "normalised axes and scored on every claim whose inputs a CSV can provide. No laboratory number in this "
    "report is invented: it comes from the files listed below, or there is none."
)

CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1200px;color:#222;line-height:1.4}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;width:100%;font-size:.85em}td,th{border:1px solid #ddd;padding:4px 6px;
vertical-align:top;text-align:left}th{background:#f3f3f3}
.v{font-weight:bold;white-space:nowrap;padding:1px 6px;border-radius:3px}
.holds{background:#d4edda;color:#155724}.fails{background:#f8d7da;color:#721c24}.notrun{background:#e2e3e5;color:#555}
.inconclusive{background:#fff3cd;color:#6c5300}
.synthetic{background:#fff3cd;color:#856404;font-weight:bold;padding:1px 6px;border-radius:3px}
figure{margin:1em 0;border:1px solid #eee;padding:.5em}figure img{max-width:100%}
.small{font-size:.8em;color:#555}
"""

CLS = {HOLDS: "holds", FAILS: "fails", INCONCLUSIVE: "inconclusive", NOT_RUN: "notrun"}


def _e(x) -> str:
    return html.escape(str(x))


def _badge(v: Verdict) -> str:
    return f'<span class="v {CLS[v.verdict]}">{_e(v.verdict)}</span>'


def _cell(v: Verdict | EnsembleVerdict) -> str:
    text = f"{_badge(v)}<br><span class='small'>{_e(v.quantity)}</span><br>{_e(v.values)}"
    if isinstance(v, EnsembleVerdict):
        reps = ""
        if v.replicates > 1:
            reps = " ".join(f"r{k}: " + ("not run" if r is None else _e(r.verdict))
                            for k, r in enumerate(v.per_replicate))
            reps = f"<br><span class='small'>{reps}</span>"
        on = f"<br><span class='small'>Scored on: {_e(v.scored_on)}</span>" if v.scored_on else ""
        text = (f"{_badge(v)} <span class='small'>{_e(v.note)}</span><br><span class='small'>{_e(v.quantity)}</span>"
                f"<br>{_e(v.values)}{reps}{on}")
    return text


def _summary(results: dict[str, Verdict | EnsembleVerdict]) -> str:
    n = {k: sum(v.verdict == k for v in results.values()) for k in CLS}
    text = ", ".join(f'<span class="v {CLS[k]}">{c} {_e(k)}</span>' for k, c in n.items() if c or k != INCONCLUSIVE)
    reps = max((getattr(v, "replicates", 1) for v in results.values()), default=1)
    return text + (f" (scored over {reps} replicates: 95 % t intervals of each claim's margin)" if reps > 1
                   else " (1 specimen per test)")


def _figs(figures) -> str:
    def key(f):
        d = re.match(r"\d+", f)
        return (int(d.group()) if d else 1 << 30, f)
    return ",".join(sorted(figures or [], key=key)) or "-"


def _tests_table(prog: Programme) -> str:
    rows = []
    seen = set()
    for t in prog.tests:
        seen.add(t.test_id)
        rows.append("<tr>" + "".join(f"<td>{_e(x)}</td>" for x in (
            t.test_id + (" [SYNTHETIC]" if t.synthetic else ""), _figs(t.figures), t.path, f"{t.initial_bond:g} N",
            "-" if t.wet_p is None else f"{t.wet_p:g} kPa",
            "-" if t.wet_stress_ratio is None else f"{t.wet_stress_ratio:g}",
            t.n, prog.status.get(t.test_id, "-"))) + "</tr>")
    for tid, st in prog.status.items():
        if tid not in seen:
            rows.append(f"<tr><td>{_e(tid)}</td><td colspan=6>no result file</td><td>{_e(st)}</td></tr>")
    head = "".join(f"<th>{h}</th>" for h in ("test_id", "figures", "path", "initial P_s", "wet_p", "wet stress ratio",
                                               "records", "manifest status"))
    return f"<table><tr>{head}</tr>{''.join(rows)}</table>"


def _thickness(prog: Programme) -> str:
    attrs = {}
    for t in prog.tests:
        for k, v in t.attrs.items():
            if "thickness" in k.lower():
                attrs.setdefault(k, v)
    if not attrs:
        return "<p>No thickness attributes in the result files.</p>"
    return "<table>" + "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in attrs.items()) + "</table>"


def render(prog: Programme, claims: list[Claim], dem: dict[str, EnsembleVerdict], lab: dict[str, dict[str, Verdict]],
           lab_tests: dict[str, list[Test]], figures: dict[str, tuple[str, str | None, str | None]]) -> str:
    """The report page. ``figures``: name -> (caption, PNG file name or None, base64 PNG or not-run reason)."""
    lab_files = "".join(
        f"<li><code>{_e(name)}</code>: {len(ts)} tests"
        + (' <span class="synthetic">SYNTHETIC - not laboratory measurements</span>'
           if any(t.synthetic for t in ts) else "") + "</li>" for name, ts in lab_tests.items())
    synth = {n: " (SYNTHETIC)" if any(t.synthetic for t in ts) else "" for n, ts in lab_tests.items()}
    head = "<tr><th>claim</th><th>DEM results</th>" + "".join(
        f"<th>lab: {_e(n)}{synth[n]}</th>" for n in lab) + "</tr>"
    rows = "".join(
        f"<tr><td><b>{_e(c.id)}</b><br><span class='small'>{_e(c.source)}</span><br>{_e(c.text)}"
        + (f"<br><span class='small'><i>Measured:</i> {_e(c.note)}</span>" if c.note else "") + "</td>"
        f"<td>{_cell(dem[c.id])}</td>" + "".join(f"<td>{_cell(lab[n][c.id])}</td>" for n in lab) + "</tr>"
        for c in claims)
    figs = []
    for name, (caption, png, data) in figures.items():
        if png is None:
            figs.append(f'<figure id="{name}"><figcaption><b>{_e(name)}</b>: {_e(caption)} - '
                        f'<span class="v notrun">not run</span> {_e(data)}</figcaption></figure>')
        else:
            figs.append(f'<figure id="{name}"><img alt="{_e(name)}" src="data:image/png;base64,{data}">'
                        f'<figcaption><b>{_e(name)}</b>: {_e(caption)} (<a href="{_e(png)}">{_e(png)}</a>)'
                        "</figcaption></figure>")
    problems = "".join(f"<li>{_e(p)}</li>" for p in prog.problems)
    n_syn = sum(t.synthetic for t in prog.tests)
    synthetic_dem = (f'<p><span class="synthetic">SYNTHETIC</span> {n_syn} of the {len(prog.tests)} result files are '
                     "synthetic test data (an attribute says SYNTHETIC), not simulations.</p>") if n_syn else ""
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    versions = sorted({str(t.attrs.get("dem_lab_version", "?")) for t in prog.tests}) or ["-"]
    programmes = sorted({str(t.attrs.get("programme", "-")) for t in prog.tests}) or ["-"]
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>dem-lab report: {_e(prog.directory.name)}</title>
<style>{CSS}</style></head><body>
<h1>dem-lab report: {_e(prog.directory)}</h1>
<p class="small">Generated {stamp} from result files only. Programme: {_e(", ".join(programmes))};
dem_lab_version: {_e(", ".join(versions))}. {len(prog.tests)} result files.
Figures are also saved as PNG files and in <a href="figures.pdf">figures.pdf</a>;
verdicts in <a href="claims.json">claims.json</a>.</p>
{synthetic_dem}<p>Claims on the DEM results: {_summary(dem)}</p>
<h2>Laboratory baseline: compacted Kaolin clay (seed section 4.1)</h2>
<p>{KAOLIN}</p>
<p>Laboratory files: {"<ul>" + lab_files + "</ul>" if lab_files else "none given."}</p>
<h2>Claims of the seed paper</h2>
<p class="small">Each statement of the seed paper (sections 4.1-5 and conclusions (1)-(3)) is written once in
<code>reports/claims.toml</code> with its evaluator and tolerances. Verdicts: <i>holds</i>, <i>does not hold</i>,
<i>not run</i> (inputs absent). With replicates, each claim's margin (&gt; 0 where it holds) is scored over the
replicates: <i>holds</i> where its 95 % t interval lies above 0, <i>does not hold</i> where it lies below,
<i>inconclusive</i> where it straddles 0; numbers that vary between replicates show as mean [95 % interval]
(docs/reports.md).</p>
<table>{head}{rows}</table>
<h2>Tests</h2>
{_tests_table(prog)}
{"<p>Problems:</p><ul>" + problems + "</ul>" if problems else ""}
<h2>Out-of-plane thickness convention</h2>
<p class="small">Table I stiffnesses are per unit length; P_s is a force. The thickness attributes of the
result files state the convention (see claim <code>s42_bonding_stress</code> for the Eq. 4 check).</p>
{_thickness(prog)}
<h2>Figures</h2>
{"".join(figs)}
<script>/* count images that failed to decode: 0 means every figure shows */
window.addEventListener("load", () => {{document.body.dataset.brokenImages =
  [...document.images].filter(i => !i.complete || i.naturalWidth === 0).length;}});</script>
</body></html>
"""
