"""Why does coordination fall on collapse (seed Fig. 11a says the contacts increase)? Counts per definition.

Reads the result files of isotropic wetting tests (``figures`` listing 11, e.g. ``wet_*_p100_*`` of
``study_protocol.toml``); nothing is simulated. From the snapshots before (``start:wet``) and after
(``end:wet``) the release of ``P_s`` it counts particle-particle contacts by four definitions:

* ``geometric``: overlapping pairs (the ``coordination`` record variable; the snapshot's contacts);
* ``compressive``: overlapping pairs whose spring force exceeds the adhesion, ``N - P_s > 0``: the
  contacts that carry the external load (``N`` of seed Eq. 7 > 0); the rest are held by adhesion;
* ``mechanical``: geometric contacts between non-rattlers (discs with fewer than 2 contacts, walls
  not counted, removed until none is left);
* ``near``: pairs whose surface gap is below ``--near-gap`` x the smaller radius (default 0.05), an
  image-analysis count that does not see tiny gaps;
* ``capillary``: geometric contacts plus the pairs whose surface gap lies in ``[0, c)``, ``c`` the
  capillary range in m (``--capillary-range``; default each file's ``material_capillary_range``,
  0 for files written before the option, when it equals ``geometric``): the pairs joined by a contact
  or a capillary bridge while ``P_s > 0`` (docs/physics.md, "Rupture"); after the release the
  bridges carry nothing, so "after" counts the pairs a bridge would join;

with the share of the orientation bins in which each count rises, and what becomes of the contacts
held by adhesion (``N < P_s``) before the release. Per control (attr ``stage_control``) and capillary
range of the run (attr ``material_capillary_range``), mean [95 % t interval] over the replicates.
Usage::

    python benchmarks/contact_definitions.py runs/study [--near-gap 0.05] [--capillary-range 5e-4] [--md out.md]
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
import xarray as xr
from dem_lab.reports.ensemble import t_interval

DEFINITIONS = ("geometric", "compressive", "mechanical", "near", "capillary")
N_BINS = 18


def _snapshot(ds, label: str) -> dict:
    k = int(np.flatnonzero(ds["snapshot_label"].values.astype(str) == label)[0])
    keep = ds["snap_contact_i"].values[k] >= 0
    rec = int(ds["snapshot_record"].values[k])
    return {"x": ds["snap_x"].values[k], "y": ds["snap_y"].values[k],
            "i": ds["snap_contact_i"].values[k][keep].astype(int),
            "j": ds["snap_contact_j"].values[k][keep].astype(int),
            "f_n": ds["snap_contact_fn"].values[k][keep], "p_s": float(ds["P_s"].values[rec])}


def _angles(x, y, i, j) -> np.ndarray:
    return np.degrees(np.arctan2(y[j] - y[i], x[j] - x[i])) % 180.0


def _hist(theta) -> np.ndarray:
    return np.histogram(theta, bins=N_BINS, range=(0.0, 180.0))[0].astype(float)


def _non_rattlers(n: int, i, j) -> np.ndarray:
    alive = np.ones(n, bool)
    while True:
        m = alive[i] & alive[j]
        deg = np.bincount(i[m], minlength=n) + np.bincount(j[m], minlength=n)
        dead = alive & (deg < 2)
        if not dead.any():
            return alive
        alive &= ~dead


def counts(snap: dict, radius: np.ndarray, near_gap: float, capillary_range: float = 0.0) -> dict:
    """Contacts per disc (2 x count / N) and the orientation histogram of each definition
    (``capillary_range`` in m)."""
    x, y, i, j, fn, ps = snap["x"], snap["y"], snap["i"], snap["j"], snap["f_n"], snap["p_s"]
    n = radius.size
    spring = fn - ps                              # the snapshot stores f_n = N + P_s
    sel = {"geometric": np.ones(i.size, bool), "compressive": spring - ps > 0}
    alive = _non_rattlers(n, i, j)
    sel["mechanical"] = alive[i] & alive[j]
    out = {k: (2.0 * m.sum() / n, _hist(_angles(x, y, i[m], j[m]))) for k, m in sel.items()}
    d = np.hypot(x[:, None] - x[None], y[:, None] - y[None]) - (radius[:, None] + radius[None])
    rmin = np.minimum(radius[:, None], radius[None])
    ni, nj = np.nonzero(np.triu(d < near_gap * rmin, 1))
    out["near"] = (2.0 * ni.size / n, _hist(_angles(x, y, ni, nj)))
    bi, bj = np.nonzero(np.triu((d >= 0.0) & (d < capillary_range), 1))  # bridged across a gap
    out["capillary"] = (2.0 * (i.size + bi.size) / n,
                        _hist(np.concatenate((_angles(x, y, i, j), _angles(x, y, bi, bj)))))
    out["held_by_adhesion"] = 2.0 * np.sum(spring - ps < 0) / n
    return out


def fate_of_adhesive_contacts(before: dict, after: dict) -> tuple[float, float]:
    """Of the contacts held by adhesion before the release (``N < P_s``): the share still closed after,
    and the share of all contacts lost on release that were held by adhesion."""
    ps = before["p_s"]
    held = (before["f_n"] - ps) - ps < 0
    pairs_after = set(zip(after["i"].tolist(), after["j"].tolist(), strict=True))
    closed_after = np.array([(a, b) in pairs_after for a, b in zip(before["i"], before["j"], strict=True)])
    lost = ~closed_after
    kept = float(np.mean(closed_after[held])) if held.any() else math.nan
    share = float(np.sum(lost & held) / max(np.sum(lost), 1))
    return kept, share


def study(directory: Path, near_gap: float, capillary_range: float | None = None) -> str:
    """The markdown tables; ``capillary_range`` (m) overrides each file's own for ``capillary``."""
    rows = defaultdict(list)
    for f in sorted(directory.glob("*.nc")):
        with xr.open_dataset(f) as ds:
            if "11" not in str(ds.attrs.get("figures", "")).split(",") or "snapshot_label" not in ds:
                continue
            labels = set(ds["snapshot_label"].values.astype(str))
            if not {"start:wet", "end:wet"} <= labels:
                continue
            ds = ds.load()
        radius = ds["radius"].values
        run_range = float(ds.attrs.get("material_capillary_range", 0.0))
        c = run_range if capillary_range is None else capillary_range
        before, after = _snapshot(ds, "start:wet"), _snapshot(ds, "end:wet")
        cb, ca = counts(before, radius, near_gap, c), counts(after, radius, near_gap, c)
        kept, share = fate_of_adhesive_contacts(before, after)
        key = (str(ds.attrs.get("stage_control", "equilibrium")), float(ds.attrs.get("initial_P_s", math.nan)),
               float(ds.attrs.get("wet_p", math.nan)), run_range, c)
        rows[key].append({"before": cb, "after": ca, "kept": kept, "lost_share": share,
                          "de": float(ds["e"].values[ds["end_of_stage"].values == 1][-2]
                                      - ds["e"].values[ds["end_of_stage"].values == 1][-1])})
    md = []
    for (ctl, ps, p, run_range, c), rs in sorted(rows.items()):
        md.append(f"\n#### {ctl}, P_s = {ps:g} N released at p = {p:g} kPa, capillary range of the run "
                  f"{run_range * 1e3:g} mm, counted at {c * 1e3:g} mm ({len(rs)} specimens)\n")
        md.append("| definition | contacts per disc before | after | share of bins that rise |")
        md.append("|---|---|---|---|")
        for d in DEFINITIONS:
            b = [r["before"][d][0] for r in rs]
            a = [r["after"][d][0] for r in rs]
            rise = [float(np.mean(r["after"][d][1] > r["before"][d][1])) for r in rs]
            md.append(f"| {d} | {_iv(b)} | {_iv(a)} | {_iv(rise, '.2f')} |")
        held = [r["before"]["held_by_adhesion"] for r in rs]
        md.append(f"\nHeld by adhesion before the release (N < P_s): {_iv(held)} per disc; of these, "
                  f"{_iv([r['kept'] for r in rs], '.2f')} are still closed after it; they are "
                  f"{_iv([r['lost_share'] for r in rs], '.2f')} of the contacts that open.")
    return "\n".join(md) + "\n"


def _iv(values, fmt: str = ".3f") -> str:
    v = [x for x in values if math.isfinite(x)]
    if len(v) < 2:
        return f"{v[0]:{fmt}}" if v else "-"
    m, lo, hi = t_interval(v)
    return f"{m:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("directory", type=Path)
    ap.add_argument("--near-gap", type=float, default=0.05, help="near: surface gap / smaller radius below this")
    ap.add_argument("--capillary-range", type=float, default=None, metavar="M",
                    help="capillary: surface gap below this, in m (default: each file's material_capillary_range)")
    ap.add_argument("--md", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.capillary_range is not None and not (math.isfinite(args.capillary_range) and args.capillary_range >= 0):
        ap.error(f"--capillary-range = {args.capillary_range!r} m: must be finite and >= 0")
    md = study(args.directory, args.near_gap, args.capillary_range)
    if args.md:
        args.md.write_text(md)
    print(md)


if __name__ == "__main__":
    main()
