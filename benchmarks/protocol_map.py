"""The protocol map of conclusion (1): preparation x loading control x release rate x boundary
(docs/reproduction.md, "The protocol map").

For each cell of the map and each specimen seed, on the public cell API:

* the saturated curve (``P_s = 0``): the specimen loaded through the ladder (1, 10, 100, 1000 kPa
  by default), ``e`` at the end of each loading stage. Under constant-rate loading (``rate``) the
  stage ends when the stress reaches ``p`` with the specimen moving (``e_dyn``); a copy is then held
  at ``p`` to equilibrium (``e``): the quasi-static part. The ramp goes on from the moving state;
* the collapse: a second specimen with ``P_s = 20 N`` set before loading, loaded the same way; at each
  ladder stress a copy releases ``P_s`` (``wet``, in ``--increments`` steps or at ``--release-rate``
  N/s) and ``de = e_before - e_after`` is its collapse;
* the post-collapse offset ``(e_after - e_sat) / de`` at each stress (0: on the saturated curve).

Controls: ``equilibrium`` (every stage to equilibrium), ``hold`` (stages held ``--hold`` s of physical
time once at target), ``rate`` (``compress`` at the inertial number ``--inertial-number`` at each
target stress, wetting held to equilibrium; with ``--wet-from held`` each bonded copy is first held at
``p`` to equilibrium, as the saturated copy is, and ``e_before`` is that held state). The summary per
cell: the saturated compaction ``e(1) - e(p_ref)`` (``p_ref`` 100 kPa), the collapse curve with the
held-out interior-maximum test (``protocol_study.held_out_from``: peak stress chosen on the first half
of the seeds, tested on the other half; with ``table --p-star P`` fixed in advance at ``P`` kPa, chosen
on other specimens' maps, and tested on every seed: a cell of 2-3 specimens), the offsets; means with
95 % t intervals over the seeds.
Each (cell, seed) is one JSON line appended to ``--raw``, so a run can stop and go on. Usage::

    python benchmarks/protocol_map.py run --prep random --control equilibrium --seeds 0-5 --raw map.jsonl
    python benchmarks/protocol_map.py table map.jsonl --md out.md --json out.json
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from dem_lab.reports.ensemble import t_interval
from protocol_study import held_out_from

from dem_lab import Fidelity, Specimen, TriaxialCell

LADDER = (1.0, 10.0, 100.0, 1000.0)
P_S = 20.0
P_REF = 100.0


def cell_key(args) -> dict:
    return {"prep": args.prep, "control": args.control, "release": args.release, "boundary": args.boundary,
            "n": args.n, "hold_s": args.hold if args.control == "hold" else None,
            "inertial_number": args.inertial_number if args.control == "rate" else None,
            "wet_from": args.wet_from if args.control == "rate" else None}


def _load(cell, p, args, reached: dict) -> float | None:
    """One loading stage of the cell's control; returns e at its end (the moving state under ``rate``)
    and keeps the mean stress measured there (kPa) in ``reached[p]``."""
    if args.control == "rate":
        cell.compress(p, inertial_number=args.inertial_number)
    else:
        cell.compress(p)
    reached[p] = 0.5 * sum(cell.measure.stresses())
    return cell.measure.void_ratio()


def _wet(cell, args) -> None:
    if args.release.startswith("rate"):
        cell.wet(rate=float(args.release.split()[1]))
    else:
        cell.wet(increments=int(args.release.split()[0]))


def run_seed(seed: int, args) -> dict:
    spec = Specimen.paper(n=args.n, seed=seed, boundary=args.boundary, preparation=args.prep)
    hold = args.hold if args.control == "hold" else None
    t0, c0 = time.perf_counter(), time.process_time()

    def new_cell():
        return TriaxialCell(spec, fidelity=Fidelity.quick(), progress=False, stage_duration=hold)
    sat, e_sat, e_sat_dyn, p_sat, p_bonded = new_cell(), {}, {}, {}, {}
    for p in args.ladder:
        e = _load(sat, p, args, p_sat)
        if args.control == "rate":
            e_sat_dyn[p] = e
            held = copy.deepcopy(sat)
            held.compress(p)
            e = held.measure.void_ratio()
        e_sat[p] = e
    bonded, e_before, e_after = new_cell(), {}, {}
    bonded.set_adhesion(P_S)
    for p in args.ladder:
        e_before[p] = _load(bonded, p, args, p_bonded)
        wet = copy.deepcopy(bonded)
        if args.control == "rate" and args.wet_from == "held":   # as the saturated copy: at rest at p, then wetted
            wet.compress(p)
            e_before[p] = wet.measure.void_ratio()
        _wet(wet, args)
        e_after[p] = wet.measure.void_ratio()
    return {**cell_key(args), "seed": seed, "e0": spec.void_ratio, "ladder": list(args.ladder),
            "e_sat": e_sat, "e_sat_dyn": e_sat_dyn, "e_before": e_before, "e_after": e_after,
            "p_reached_sat": p_sat, "p_reached_bonded": p_bonded,
            "seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0}


def _seeds(text: str) -> list[int]:
    """``"0-3,5,6"`` -> [0, 1, 2, 3, 5, 6]."""
    out = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += range(int(lo), int(hi or lo) + 1)
    return out


def run(args) -> None:
    raw = Path(args.raw)
    done = set()
    if raw.exists():
        for line in raw.read_text().splitlines():
            r = json.loads(line)
            done.add((json.dumps({k: r.get(k) for k in cell_key(args)}, sort_keys=True), r["seed"]))
    key = json.dumps(cell_key(args), sort_keys=True)
    for seed in _seeds(args.seeds):
        if (key, seed) in done:
            continue
        row = run_seed(seed, args)
        with raw.open("a") as fh:
            fh.write(json.dumps(row) + "\n")
        print(f"{key} seed {seed}: {row['seconds']:.0f} s", flush=True)


# ============================================================================ tables
def _fmt(values) -> str:
    v = [x for x in values if math.isfinite(x)]
    if len(v) < 2:
        return f"{v[0]:.4f} (n=1)" if v else "-"
    m, lo, hi = t_interval(v)
    return f"{m:.4f} [{lo:.4f}, {hi:.4f}]"


def _triple(t) -> str:
    return f"{t[0]:.4f} [{t[1]:.4f}, {t[2]:.4f}]"


def _name(r) -> str:
    ctl = r["control"] + (f" {r['hold_s'] * 1e3:g} ms" if r["control"] == "hold" else "") + \
        (f" I={r['inertial_number']:g}" if r["control"] == "rate" else "")
    release = f"{r['release']} increments" if r["release"].isdigit() else r["release"]
    held = " (wetted after a hold at p)" if r.get("wet_from") == "held" else ""
    return f"{r['prep']}, {ctl}{held}, {release}, {r['boundary']} {r['n']}"


def summarise(rows: list[dict], p_star: float | None = None) -> dict:
    """Per map cell: seeds, the saturated compaction, the collapse curve, the held-out test (``p_star``:
    the peak stress fixed in advance, tested on every seed), offsets."""
    cells = defaultdict(list)
    for r in rows:
        cells[_name(r)].append(r)
    out = {}
    for name, rs in cells.items():
        ps = [float(p) for p in rs[0]["ladder"]]
        get = {k: [[r[k].get(str(p), r[k].get(p, math.nan)) if r.get(k) else math.nan for p in ps] for r in rs]
               for k in ("e_sat", "e_sat_dyn", "e_before", "e_after", "p_reached_sat", "p_reached_bonded")}
        e_sat, e_b, e_a = (np.array(get[k], float) for k in ("e_sat", "e_before", "e_after"))
        de = e_b - e_a
        offset = (e_a - e_sat) / de
        i_ref = ps.index(P_REF) if P_REF in ps else len(ps) - 1
        de_by = {(P_S, r["seed"]): {p: float(de[k, j]) for j, p in enumerate(ps)} for k, r in enumerate(rs)}
        held = held_out_from(de_by, p_star if p_star in ps else None).get(P_S)
        out[name] = {
            "seeds": [r["seed"] for r in rs], "ladder": ps, "seconds": float(sum(r["seconds"] for r in rs)),
            "cpu_seconds": float(sum(r.get("cpu_seconds", math.nan) for r in rs)),
            "e0": [r["e0"] for r in rs],
            "sat_compaction": (e_sat[:, 0] - e_sat[:, i_ref]).tolist(), "p_ref": ps[i_ref],
            "sat_dyn_compaction": (np.array(get["e_sat_dyn"], float)[:, 0]
                                   - np.array(get["e_sat_dyn"], float)[:, i_ref]).tolist(),
            "e_sat": e_sat.tolist(), "e_sat_dyn": get["e_sat_dyn"], "e_before": e_b.tolist(),
            "e_after": e_a.tolist(), "de": de.tolist(), "offset": offset.tolist(), "held_out": held,
            "p_reached_sat": get["p_reached_sat"], "p_reached_bonded": get["p_reached_bonded"],
        }
    return out


def markdown(summary: dict) -> str:
    md = ["| cell (prep, control, release, boundary) | seeds | sat. e(1) - e(100) | dynamic (ramp) e(1) - e(100) | "
          "held-out p* (kPa) | de(p*) - de(p_low) | de(p*) - de(p_high) | offset / de at 1 kPa | at p* |",
          "|---|---|---|---|---|---|---|---|---|"]
    for name, c in summary.items():
        h = c["held_out"]
        held = [f"{h['p_star']:g} ({h['n_select'] or 'fixed in advance'}/{h['n_test']})", _triple(h["low"]),
                _triple(h["high"])] if h else ["-"] * 3
        at_star = c["ladder"].index(h["p_star"]) if h else 0
        md.append(f"| {name} | {len(c['seeds'])} | {_fmt(c['sat_compaction'])} | {_fmt(c['sat_dyn_compaction'])} | "
                  + " | ".join(held) + f" | {_fmt([row[0] for row in c['offset']])} | "
                  f"{_fmt([row[at_star] for row in c['offset']])} |")
    for name, c in summary.items():
        cpu = f", {c['cpu_seconds'] / 60:.0f} min CPU" if math.isfinite(c["cpu_seconds"]) else ""
        md.append(f"\n### {name} ({len(c['seeds'])} seeds {c['seeds']}, {c['seconds'] / 60:.0f} min wall{cpu})\n")
        md.append("| p (kPa) | e_sat | e_sat at the ramp's end | e bonded before | e after wetting | de | offset "
                  "(e_after - e_sat) / de | p reached, sat / bonded (kPa) |")
        md.append("|---|---|---|---|---|---|---|---|")
        for j, p in enumerate(c["ladder"]):
            col = [[row[j] for row in c[k]] for k in ("e_sat", "e_sat_dyn", "e_before", "e_after", "de", "offset")]
            col.append(f"{_fmt([row[j] for row in c['p_reached_sat']])} / "
                       f"{_fmt([row[j] for row in c['p_reached_bonded']])}")
            md.append(f"| {p:g} | " + " | ".join(v if isinstance(v, str) else _fmt(v) for v in col) + " |")
        h = c["held_out"]
        if h:
            chosen = f"chosen on {h['n_select']} seeds" if h["n_select"] else "fixed in advance"
            md.append(f"\nHeld-out interior maximum: p* = {h['p_star']:g} kPa {chosen}; on "
                      f"{h['n_test']}: de(p*) - de({h['p_low']:g}) = {h['low'][0]:.4f} [{h['low'][1]:.4f}, "
                      f"{h['low'][2]:.4f}], de(p*) - de({h['p_high']:g}) = {h['high'][0]:.4f} [{h['high'][1]:.4f}, "
                      f"{h['high'][2]:.4f}]")
    return "\n".join(md) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--prep", default="random", choices=("random", "friction", "moist"))
    r.add_argument("--control", default="equilibrium", choices=("equilibrium", "hold", "rate"))
    r.add_argument("--release", default="4", help="'K' increments or 'rate R' (N/s)")
    r.add_argument("--hold", type=float, default=1e-3, help="s of physical time per stage (control hold)")
    r.add_argument("--inertial-number", type=float, default=1e-3, help="control rate: I at each target stress")
    r.add_argument("--wet-from", default="moving", choices=("moving", "held"),
                   help="control rate: wet the bonded copy from the ramp's moving end, or after holding it at p "
                        "to equilibrium (the quick programme's Fig. 6b tests)")
    r.add_argument("--n", type=int, default=200)
    r.add_argument("--boundary", default="periodic", choices=("periodic", "walls"))
    r.add_argument("--seeds", default="0-5")
    r.add_argument("--ladder", type=float, nargs="+", default=list(LADDER))
    r.add_argument("--raw", required=True)
    t = sub.add_parser("table")
    t.add_argument("raw", nargs="+")
    t.add_argument("--md", type=Path)
    t.add_argument("--json", type=Path)
    t.add_argument("--p-star", type=float, default=None,
                   help="kPa: the peak stress fixed in advance (on other specimens), its paired differences tested "
                        "on every seed of each cell instead of chosen on half of them (cells whose ladder lacks it: "
                        "the split)")
    args = ap.parse_args(argv)
    if args.cmd == "run":
        run(args)
        return
    rows = [json.loads(line) for f in args.raw for line in Path(f).read_text().splitlines() if line.strip()]
    summary = summarise(rows, args.p_star)
    text = markdown(summary)
    if args.md:
        args.md.write_text(text)
    else:
        print(text)
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "cells": summary}, indent=1, default=float))


if __name__ == "__main__":
    main()
