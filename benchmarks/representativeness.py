"""Representativeness of small specimens: periodic cells of 100-800 discs against walled specimens.

Three measurements per specimen (docs/physics.md, "Representativeness"), each a test of one
programme run on ``--seeds`` specimen seeds (replicates, 1 ms stage control as the paper programmes):

* ``wet_Ps20_p100``: P_s = 20 N applied before loading, isotropic compression to p = 100 kPa through
  the study's ladder, P_s released in 4 increments; the measurement is the collapse ``de`` (and the
  volumetric strain ``depsv``) over the wetting (seed Figs. 6b, 7);
* ``shear_p196_Ps0`` and ``shear_p196_Ps5``: P_s = 0 or 5 N, compression to p = 196 kPa, shear at
  constant p to 6 % axial strain; the measurement is the peak principal stress ratio sigma1 / sigma3 of
  the shear curve averaged over 0.005 axial-strain windows (``Test.shear_states``; seed Fig. 8).

``run`` writes the programme for one boundary and size into ``DIR/programme.toml`` and runs it there
(``dem-lab run``; a second ``run`` on the same directory resumes it). ``table`` reads run directories
(this script's and any earlier run of the same tests, e.g. the protocol study's ``wet_1ms_Ps20_p100``),
pools the tests by boundary, size and specimen seed, and writes per size the mean, the standard
deviation and the 95 % t interval over the specimens, and the smallest periodic size that matches the
reference (the walled paper specimen, else the largest walled size) in all three measurements: its
mean within one reference standard deviation of the reference mean. Usage::

    python benchmarks/representativeness.py run --boundary periodic --n 200 --out runs/rep/periodic_200
    python benchmarks/representativeness.py table runs/rep/* runs/study --md out.md --json out.json

``run --dry-run`` writes and checks the programme without running it (the tests' smoke run, with
``table`` on a tiny run of the same tests).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from dem_lab.reports import load_programme
from dem_lab.reports.ensemble import t_interval

LADDER = "[1, 2, 5, 10, 20, 50, 100, 200, 400, 1000, 2000]"
PROGRAMME = """# Representativeness study (benchmarks/representativeness.py; docs/physics.md)
[programme]
name = "representativeness_{boundary}_{n}"
description = "Collapse at 100 kPa (P_s = 20 N) and constant-p shear peaks (P_s = 0, 5 N), {boundary}, {n} discs"
stage_duration_s = 0.001
replicates = {seeds}

[specimen]
seed = {seed}
n = {n}
{boundary_line}
[fidelity]
preset = "{preset}"

{wet_test}[[test]]
id = "shear_p196_Ps{{P_s}}"
figures = "8"
stages = [
    {{ stage = "set_adhesion", P_s_N = "{{P_s}}" }},
    {{ stage = "compress", p_kPa = 196, via_kPa = [1, 2, 5, 10, 20, 50, 98] }},
    {{ stage = "shear", path = "constant_p", axial_strain = 0.06 }},
]
[test.sweep]
P_s = [0, 5]
"""

WET_TEST = """[[test]]
id = "wet_Ps20_p100"
figures = "6b,7"
stages = [
    {{ stage = "set_adhesion", P_s_N = 20 }},
    {{ stage = "compress", p_kPa = 100, via_kPa = {ladder} }},
    {{ stage = "wet", increments = 4 }},
]

"""

#: measurement -> (what it is, unit)
MEASURES = {"de_wet_Ps20_p100": ("collapse de on wetting at p = 100 kPa, P_s = 20 N", "-"),
            "peak_ratio_Ps0": ("peak sigma1/sigma3, constant p = 196 kPa, P_s = 0", "-"),
            "peak_ratio_Ps5": ("peak sigma1/sigma3, constant p = 196 kPa, P_s = 5 N", "-")}


def programme_text(boundary: str, n: int, seeds: int, seed: int, preset: str, wet: bool = True) -> str:
    """The study's programme; ``wet=False`` leaves the wetting test out (for a size whose wetting tests an
    earlier run of the same test holds, e.g. the protocol study's ``wet_1ms_Ps20_p100``)."""
    line = f'boundary = "{boundary}"\n' if boundary == "periodic" else ""
    return PROGRAMME.format(boundary=boundary, n=n, seeds=seeds, seed=seed, preset=preset, ladder=LADDER,
                            boundary_line=line, wet_test=WET_TEST.format(ladder=LADDER) if wet else "")


def run(args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    prog = out / "programme.toml"
    text = programme_text(args.boundary, args.n, args.seeds, args.seed, args.preset, wet=not args.shear_only)
    if prog.exists() and prog.read_text() != text:
        sys.exit(f"{prog} holds another programme: use another --out")
    prog.write_text(text)
    cmd = ["dem-lab", "resume" if (out / "manifest.json").exists() else "run"]
    cmd += [str(out)] if cmd[1] == "resume" else [str(prog), "--out", str(out)]
    cmd += ["--workers", str(args.workers), "--no-progress"]
    if args.dry_run:  # the programme written and checked as `dem-lab run` checks it; nothing simulated
        from dem_lab.paths import load_programme as check_programme

        check_programme(prog)
        print(" ".join(cmd))
        return
    sys.exit(subprocess.call(cmd))


def measurement(t) -> tuple[str, float] | None:
    """``(name, value)`` of a result file, or None for a test this study does not measure."""
    base = t.base_id
    if t.wets and t.path == "isotropic" and t.initial_bond == 20 and t.wet_p is not None and abs(t.wet_p - 100) < 1:
        return "de_wet_Ps20_p100", float(t.collapse()["de"])
    if base.startswith("shear_p196_Ps") and t.shears and not t.wets and t.path == "constant_p":
        _, states = t.shear_states()
        return f"peak_ratio_Ps{t.initial_bond:g}", float(np.nanmax(states["stress_ratio"]))
    return None


def group_key(t) -> tuple[str, int]:
    return str(t.attrs.get("specimen_boundary", "walls")), int(t.attrs["specimen_n"])


def collect(directories) -> dict:
    """(boundary, n) -> measurement -> {seed: value}; a seed measured twice keeps its first value."""
    out = defaultdict(lambda: defaultdict(dict))
    for d in directories:
        for t in load_programme(d).tests:
            if str(t.attrs.get("stage_control")) != "duration 0.001 s":
                continue
            m = measurement(t)
            if m is not None:
                out[group_key(t)][m[0]].setdefault(int(t.attrs.get("seed", 0)), m[1])
    return out


def summary(values) -> dict:
    v = np.array([x for x in values if math.isfinite(x)])
    if v.size < 2:
        return {"n": int(v.size), "mean": float(v.mean()) if v.size else math.nan, "sd": math.nan,
                "lo": math.nan, "hi": math.nan}
    m, lo, hi = t_interval(v)
    return {"n": int(v.size), "mean": m, "sd": float(v.std(ddof=1)), "lo": lo, "hi": hi}


def table(args) -> None:
    data = collect([Path(d) for d in args.dirs])
    rows = {k: {m: summary(by_seed.values()) | {"seeds": sorted(by_seed)} for m, by_seed in v.items()}
            for k, v in data.items()}
    walled = sorted(k for k in rows if k[0] == "walls")
    ref = walled[-1] if walled else None
    matches, per_measure = {}, {}
    for k in sorted(rows):
        if k[0] != "periodic" or ref is None:
            continue
        ok = {}
        for m in MEASURES:
            a, r = rows[k].get(m), rows[ref].get(m)
            ok[m] = bool(a and r and math.isfinite(r["sd"]) and abs(a["mean"] - r["mean"]) <= r["sd"])
        matches[k], per_measure[k] = all(ok.values()), ok
    smallest = min((k[1] for k, v in matches.items() if v), default=None)
    md = ["| boundary | discs | " + " | ".join(MEASURES) + " |", "|---|---|" + "---|" * len(MEASURES)]
    for k in sorted(rows, key=lambda k: (k[0] != "periodic", k[1])):
        cells = []
        for m in MEASURES:
            s = rows[k].get(m)
            cells.append("-" if not s else f"{s['mean']:.4f} sd {s['sd']:.4f} [{s['lo']:.4f}, {s['hi']:.4f}] "
                         f"({s['n']} specimens)")
        md.append(f"| {k[0]} | {k[1]} | " + " | ".join(cells) + " |")
    md.append("")
    md.append(f"Reference: {ref[0]} {ref[1]} discs. " if ref else "No walled reference. ")
    md.append("Match (periodic mean within one reference sd, all three): "
              + ", ".join(f"{k[1]}: {'yes' if v else 'no'}" for k, v in sorted(matches.items()))
              + f". Smallest matching periodic size: {smallest if smallest else 'none'}.")
    md.append("")
    md.append("Per measurement (periodic mean within one reference sd): " + "; ".join(
        f"{k[1]}: " + ", ".join(f"{m} {'yes' if v else 'no'}" for m, v in ok.items())
        for k, ok in sorted(per_measure.items())) + ".")
    text = "\n".join(md)
    print(text)
    if args.md:
        Path(args.md).write_text(text + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": {f"{k[0]}_{k[1]}": v for k, v in rows.items()},
                                               "reference": list(ref) if ref else None,
                                               "matches": {str(k[1]): v for k, v in matches.items()},
                                               "matches_per_measure": {str(k[1]): v for k, v in per_measure.items()},
                                               "smallest_matching_periodic_n": smallest}, indent=1))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the study's tests for one boundary and size")
    r.add_argument("--boundary", choices=("walls", "periodic"), required=True)
    r.add_argument("--n", type=int, required=True, help="discs per specimen")
    r.add_argument("--seeds", type=int, default=8, help="specimens (seeds --seed ..)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--preset", choices=("quick", "paper"), default="quick", help="fidelity preset")
    r.add_argument("--workers", type=int, default=1)
    r.add_argument("--shear-only", action="store_true", help="leave the wetting test out")
    r.add_argument("--out", required=True)
    r.add_argument("--dry-run", action="store_true",
                   help="write and check the programme, print the command, run nothing")
    t = sub.add_parser("table", help="tables from run directories")
    t.add_argument("dirs", nargs="+")
    t.add_argument("--md")
    t.add_argument("--json")
    args = p.parse_args(argv)
    (run if args.command == "run" else table)(args)


if __name__ == "__main__":
    main()
