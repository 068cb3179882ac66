"""Walled stepping after the periodic cell came in, against the code before, side by side.

The step kernel now reaches the walls through ``core.boundary``'s roles (the periodic cell is the
other kind). This times 20-step ``Simulation.run`` calls (the cell's servo interval) of the same
walled state on the current code and on a copy of ``dem_lab/core`` from before (``--before``, as
``dem-lab bench batch --before``), in rounds of ``--calls`` calls each, the variants taking turns in
a new random order each round; it reports the median of the per-round time ratios (after / before)
and checks that both give the same state bit for bit.

    git archive <commit> | tar -x -C /tmp/before
    python benchmarks/walls_after_periodic.py --before /tmp/before/dem_lab/core --json FILE
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import time

import numpy as np

from dem_lab.bench.batch import clone, load_core
from dem_lab.bench.machine import machine_info
from dem_lab.core import Simulation
from dem_lab.specimen import Specimen


def scene(n: int, seed: int = 0) -> Simulation:
    """A specimen compressed by its walls for 4000 steps, walls still moving."""
    spec = Specimen.generate(n=n, seed=seed)
    sim = Simulation(spec.pos, spec.radius, spec.wall_pos, dt=2e-7, p_s=5.0)
    w = spec.wall_pos
    scale = np.r_[[w[1] - w[0]] * 2, [w[3] - w[2]] * 2] / (w[3] - w[2])
    sim.wall_vel[:] = 0.2 * np.array([1.0, -1.0, 1.0, -1.0]) * scale
    sim.run(4000)
    return sim


def compare(n: int, before, rounds: int, calls: int) -> dict:
    base = scene(n)
    variants = {"after": clone(base), "before": clone(base, core=before)}
    for v in variants.values():
        v.wall_vel[:] = base.wall_vel
        v.run(20)  # compile / warm
    times = {k: [] for k in variants}
    rng = random.Random(0)
    for _ in range(rounds):
        order = list(variants)
        rng.shuffle(order)
        for k in order:
            sim = variants[k]
            t0 = time.perf_counter()
            for _ in range(calls):
                sim.run(20)
            times[k].append(time.perf_counter() - t0)
    a, b = variants["after"], variants["before"]
    same = all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("pos", "vel", "omega", "wall_pos", "wall_load"))
    ratios = [x / y for x, y in zip(times["after"], times["before"], strict=True)]
    return {"n": n, "rounds": rounds, "calls_per_round": calls, "after_over_before": statistics.median(ratios),
            "ratio_quartiles": statistics.quantiles(ratios, n=4), "bit_identical": bool(same),
            "us_per_call_after": 1e6 * statistics.median(times["after"]) / calls}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--before", required=True, help="a copy of dem_lab/core from before the periodic cell")
    p.add_argument("--n", type=int, nargs="+", default=[150, 800])
    p.add_argument("--rounds", type=int, default=40)
    p.add_argument("--calls", type=int, default=50)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    before = load_core(args.before)
    out = {"results": [compare(n, before, args.rounds, args.calls) for n in args.n], **machine_info()}
    for r in out["results"]:
        print(f"n = {r['n']}: after / before {r['after_over_before']:.3f} (quartiles "
              f"{r['ratio_quartiles'][0]:.3f}-{r['ratio_quartiles'][2]:.3f}), bit-identical {r['bit_identical']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
