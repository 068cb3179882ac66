"""Tables of the protocol study (docs/reproduction.md) from a run of ``study_protocol.toml``.

Reads the result files of one or more programme runs (nothing is simulated; the tests of several runs
pool by specimen seed, e.g. ``study_protocol_1ms_more.toml``'s further specimens), groups them by their stage
control (attr ``stage_control``) and writes, per control, as Markdown and JSON:

* the compression curves e(p) at the end of each loading stage, per P_s: mean [95 % t interval];
* the collapse de on wetting against the wetting stress, per P_s: mean [interval];
* coordination before and after wetting (record variables ``coordination``, ``coordination_mech``);
* the claims of the seed scored over the replicates (``reports.ensemble``): the claims x control matrix;
* the time of each control: the tests' wall times (``seconds`` in ``manifest.json``) summed; each test
  ran on one core, so on an idle machine this is its CPU time, on a shared one an upper bound.

With ``--reports`` each control also gets its own report (figures and claims) in
``DIR/by_control/<control>/report`` over links to its result files. Usage::

    python benchmarks/protocol_study.py runs/study [runs/study_more] --md runs/study/tables.md --reports
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
from dem_lab.reports import build_report, load_claims, load_programme
from dem_lab.reports.ensemble import evaluate_ensemble, t_interval


def control_key(test) -> str:
    return str(test.attrs.get("stage_control", "equilibrium"))


def _order(control: str) -> float:
    return 0.0 if control == "equilibrium" else float(control.split()[1])


def interval(values) -> str:
    v = [x for x in values if math.isfinite(x)]
    if not v:
        return "-"
    if len(v) == 1:
        return f"{v[0]:.4f} (n=1)"
    m, lo, hi = t_interval(v)
    return f"{m:.4f} [{lo:.4f}, {hi:.4f}]"


LADDER = (1, 2, 5, 10, 20, 50, 100, 200, 400, 1000, 2000)   # kPa, the study's loading stages


def curves(tests) -> dict:
    """P_s -> target p -> [(e, measured p) at the end of that loading stage, per replicate] (tests without
    wetting). The k-th compress stage has the k-th target of the ladder: a stage that ends on its duration
    may end away from its target (a specimen still collapsing has shed load), so the measured p is kept."""
    out = defaultdict(lambda: defaultdict(list))
    for t in tests:
        if t.wets or t.path != "isotropic":
            continue
        end = (t.rec["end_of_stage"] == 1) & (t.rec["stage"] == "compress")
        for target, p, e in zip(LADDER, t.rec["p"][end], t.rec["e"][end], strict=False):
            out[t.initial_bond][float(target)].append((float(e), float(p)))
    return out


def _triple(mlh) -> str:
    m, lo, hi = mlh
    return f"{m:.4f} [{lo:.4f}, {hi:.4f}]"


def _mean_range(values) -> str:
    v = np.asarray(values, float)
    return "-" if v.size == 0 else f"{v.mean():.3g} ({v.min():.3g}-{v.max():.3g})"


def collapses(tests) -> dict:
    """P_s -> wetting p -> [(de, Z before, Z after, Zmech before, Zmech after), per replicate]."""
    out = defaultdict(lambda: defaultdict(list))
    for t in tests:
        if not t.wets or t.path != "isotropic":
            continue
        c = t.collapse()
        z = t.ds["coordination"].values
        zm = t.ds["coordination_mech"].values
        out[t.initial_bond][float(t.wet_p)].append(
            (float(c["de"]), float(z[c["start"]]), float(z[c["end"]]), float(zm[c["start"]]), float(zm[c["end"]])))
    return out


def held_out_maximum(tests) -> dict:
    """The interior maximum of the collapse as a property of the material, tested on held-out specimens.

    Per P_s: the wetting stress ``p*`` of the largest mean collapse is chosen on the first half of the
    specimen seeds (sorted); on the other half the paired differences ``de(p*) - de(p_low)`` and
    ``de(p*) - de(p_high)`` (lowest and highest wetting stress, same specimen) get their mean and 95 %
    t interval. Both intervals above zero (and ``p*`` inside the range): the maximum is interior beyond
    the noise; either below zero: it is not. Choosing ``p*`` and testing it on the same specimens would
    favour the noise that made it the maximum, hence the split.
    Returns P_s -> {"p_star", "p_low", "p_high", "n_select", "n_test", "low": (m, lo, hi), "high": ...}."""
    de = defaultdict(dict)                                   # (P_s, seed) -> {p: de}
    for t in tests:
        if t.wets and t.path == "isotropic":
            de[(t.initial_bond, int(t.attrs.get("seed", 0)))][float(t.wet_p)] = float(t.collapse()["de"])
    return held_out_from(de)


def held_out_from(de: dict, p_star: float | None = None) -> dict:
    """:func:`held_out_maximum` on the collapses ``de[(P_s, seed)] = {wetting p: de}``. With ``p_star``
    (kPa, an interior stress of the ladder chosen in advance, on other specimens) no seed is spent on
    choosing it: the paired differences are tested on every seed (``n_select`` 0), from 2 seeds."""
    out = {}
    for b in sorted({k[0] for k in de}):
        seeds = sorted(s for (bb, s), by in de.items() if bb == b)
        ps = sorted(set.intersection(*(set(de[(b, s)]) for s in seeds))) if seeds else []
        if len(seeds) < (4 if p_star is None else 2) or len(ps) < 3:
            continue
        if p_star is not None:
            if not ps[0] < p_star < ps[-1] or p_star not in ps:
                raise ValueError(f"p_star = {p_star!r} kPa: not an interior stress of the ladder {ps}")
            select, test, peak = [], seeds, p_star
        else:
            select, test = seeds[: len(seeds) // 2], seeds[len(seeds) // 2:]
            peak = max(ps, key=lambda p: np.mean([de[(b, s)][p] for s in select]))
        row = {"p_star": peak, "p_low": ps[0], "p_high": ps[-1], "n_select": len(select), "n_test": len(test)}
        for end, p_end in (("low", ps[0]), ("high", ps[-1])):
            row[end] = t_interval([de[(b, s)][peak] - de[(b, s)][p_end] for s in test])
        out[b] = row
    return out


def test_seconds(tests, where: dict) -> float:
    """The tests' wall times summed, from the ``manifest.json`` of each test's run directory
    (``where``: id(test) -> directory)."""
    manifests = {}
    total = 0.0
    for t in tests:
        d = where[id(t)]
        if d not in manifests:
            manifests[d] = json.loads((d / "manifest.json").read_text())["tests"]
        total += float(manifests[d].get(t.test_id, {}).get("seconds", math.nan))
    return total


def specimens(tests) -> int:
    """How many specimens (seeds) the tests ran on."""
    return len({int(t.attrs.get("seed", 0)) for t in tests})


def tables(directories: list[Path], write_reports: bool) -> tuple[str, dict]:
    groups, where = defaultdict(list), {}
    for directory in directories:
        for t in load_programme(directory).tests:
            groups[control_key(t)].append(t)
            where[id(t)] = directory
    controls = sorted(groups, key=_order)
    claims = load_claims()
    md, data = [], {"controls": controls, "per_control": {}}
    verdicts = {}
    for ctl in controls:
        tests = groups[ctl]
        reps = specimens(tests)
        verdicts[ctl] = evaluate_ensemble(claims, tests)
        cur, col = curves(tests), collapses(tests)
        secs = test_seconds(tests, where)
        md.append(f"\n### Control: {ctl} ({len(tests)} tests, {reps} specimens, {secs / 3600:.2f} test-hours)\n")
        stresses = sorted({p for by in cur.values() for p in by})
        md.append("e at the end of each loading stage (and the p measured there, kPa), mean [95 % t interval] "
                  "over the replicates:\n")
        md.append("| target p (kPa) | " + " | ".join(f"P_s = {b:g} N: e | p" for b in sorted(cur)) + " |")
        md.append("|---|" + "---|---|" * len(cur))
        for p in stresses:
            cells = []
            for b in sorted(cur):
                rows = np.array(cur[b].get(p, []), float).reshape(-1, 2)
                cells += [interval(rows[:, 0]), _mean_range(rows[:, 1])]
            md.append(f"| {p:g} | " + " | ".join(cells) + " |")
        md.append("\nCollapse de on wetting, and coordination (all contacts; mechanical, rattlers excluded) "
                  "before -> after:\n")
        md.append("| P_s (N) | wet p (kPa) | de | Z before | Z after | Z_mech before | Z_mech after |")
        md.append("|---|---|---|---|---|---|---|")
        for b in sorted(col):
            for p in sorted(col[b]):
                rows = np.array(col[b][p])
                md.append(f"| {b:g} | {p:g} | " + " | ".join(interval(rows[:, k]) for k in range(5)) + " |")
        held = held_out_maximum(tests)
        if held:
            md.append("\nInterior maximum on held-out specimens (p* chosen on the first half of the seeds, the "
                      "paired differences tested on the other half; mean [95 % t interval]):\n")
            md.append("| P_s (N) | p* (kPa) | specimens select / test | de(p*) - de(p_low) | de(p*) - de(p_high) |")
            md.append("|---|---|---|---|---|")
            for b, r in held.items():
                md.append(f"| {b:g} | {r['p_star']:g} | {r['n_select']} / {r['n_test']} | {_triple(r['low'])} "
                          f"(p_low {r['p_low']:g}) | {_triple(r['high'])} (p_high {r['p_high']:g}) |")
        data["per_control"][ctl] = {
            "held_out_maximum": {f"{b:g}": r for b, r in held.items()},
            "tests": len(tests), "specimens": reps, "test_seconds": secs,
            "curves": {f"{b:g}": {f"{p:g}": v for p, v in by.items()} for b, by in cur.items()},  # (e, p)
            "collapses": {f"{b:g}": {f"{p:g}": v for p, v in by.items()} for b, by in col.items()},
            "claims": {k: {"verdict": v.verdict, "margin": v.margin, "low": v.margin_low, "high": v.margin_high,
                           "n": v.n, "values": v.values} for k, v in verdicts[ctl].items()},
        }
        if write_reports:
            sub = directories[0] / "by_control" / ctl.replace(" ", "_")
            sub.mkdir(parents=True, exist_ok=True)
            for t in tests:
                link = sub / f"{t.test_id}_seed{t.attrs.get('seed', 0)}.nc"
                if not link.exists():
                    link.symlink_to((where[id(t)] / f"{t.test_id}.nc").resolve())
            build_report(sub)
    md.append("\n### Claims x control (ensemble verdicts; margin mean [95 % t interval])\n")
    md.append("| claim | " + " | ".join(controls) + " |")
    md.append("|---|" + "---|" * len(controls))
    for c in claims:
        cells = []
        for ctl in controls:
            v = verdicts[ctl][c.id]
            cells.append(v.verdict if math.isnan(v.margin_low) else
                         f"{v.verdict} {v.margin:.2g} [{v.margin_low:.2g}, {v.margin_high:.2g}]")
        md.append(f"| {c.id} | " + " | ".join(cells) + " |")
    return "\n".join(md) + "\n", data


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("directories", type=Path, nargs="+", metavar="DIR",
                    help="run directories; their tests pool by specimen seed")
    ap.add_argument("--md", type=Path, default=None, help="write the Markdown tables here (default: print)")
    ap.add_argument("--json", type=Path, default=None, help="write the numbers as JSON here")
    ap.add_argument("--reports", action="store_true", help="a report per control under DIR/by_control/")
    args = ap.parse_args(argv)
    md, data = tables(args.directories, args.reports)
    if args.md:
        args.md.write_text(md)
    else:
        print(md)
    if args.json:
        args.json.write_text(json.dumps(data, indent=1, default=float))


if __name__ == "__main__":
    main()
