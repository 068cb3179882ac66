"""Cell benchmark: an 800-disc isotropic compression to 100 kPa with P_s = 20 N, then wetting.

Prints, per fidelity preset, the wall time and DEM steps of each stage and the collapse de, and
writes them as JSON (``--out``). Both presets run in the same process, one after the other, so
their ratio is measured side by side. Usage::

    python benchmarks/cell_compress_wet.py [--n 800] [--presets quick,paper] [--out FILE.json]

A small run (the tests' smoke run): ``--n 80 --presets quick``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from dem_lab import Fidelity, Specimen, TriaxialCell
from dem_lab.bench.machine import machine_info


def run(preset: str, n: int, seed: int) -> dict:
    cell = TriaxialCell(Specimen.paper(n=n, seed=seed), fidelity=getattr(Fidelity, preset)(), progress=False)
    out = {"preset": preset, "n": n, "dt_s": cell.sim.dt}
    cell.set_adhesion(20.0)
    for name, stage in (("compress", lambda: cell.compress(p=100)), ("wet", lambda: cell.wet())):
        steps0, t0 = cell.sim.step_count, time.perf_counter()
        stage()
        out[f"{name}_seconds"] = time.perf_counter() - t0
        out[f"{name}_steps"] = cell.sim.step_count - steps0
        out[f"e_after_{name}"] = float(cell.results.e[-1])
    out["collapse_de"] = out["e_after_compress"] - out["e_after_wet"]
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=800)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--presets", default="quick,paper", help="comma-separated Fidelity presets (default quick,paper)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    TriaxialCell(Specimen.paper(n=args.n, seed=args.seed), progress=False).compress(p=1)  # compile
    rows = [run(p, args.n, args.seed) for p in args.presets.split(",")]
    for r in rows:
        print(f"{r['preset']:>6}: compress {r['compress_steps']} steps {r['compress_seconds']:.1f} s, "
              f"wet {r['wet_steps']} steps {r['wet_seconds']:.1f} s, de = {r['collapse_de']:.4f}")
    result = {"machine": machine_info(), "rows": rows}
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
