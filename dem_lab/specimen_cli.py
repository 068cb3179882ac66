"""Generate (or fetch from the library) a specimen and report void ratio, coordination, time."""

from __future__ import annotations

import json
import sys
import time

from .specimen import BOUNDARIES, PAPER_E0, PAPER_N, Specimen


def add_arguments(p) -> None:
    p.add_argument("--n", type=int, default=PAPER_N, help="number of discs (default: the paper's 5443)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--e0", type=float, default=PAPER_E0, help="target 2D void ratio (default 0.262)")
    p.add_argument("--boundary", choices=BOUNDARIES, default="walls",
                   help="walls (a box, default) or periodic (a periodic cell, docs/physics.md)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def box_of(spec: Specimen) -> list[float]:
    """``[x_left, x_right, y_bottom, y_top]`` (m): the walls, or the periodic cell's rectangle from the origin."""
    return [float(v) for v in spec.bounded_by.box(spec.shape)]


def main(args) -> int:
    t0 = time.perf_counter()
    try:
        spec = Specimen.paper(n=args.n, seed=args.seed, e0=args.e0, boundary=args.boundary)
    except RuntimeError as exc:   # the relaxation did not converge for this draw
        print(f"dem-lab specimen: n = {args.n}, seed = {args.seed}, e0 = {args.e0:g}: {exc}", file=sys.stderr)
        return 2
    out = {
        "n": spec.n, "seed": args.seed, "void_ratio": spec.void_ratio,
        "boundary": spec.boundary, "coordination": spec.coordination(), "box_m": box_of(spec),
        "generation_seconds": spec.info.get("generation_seconds"),
        "seconds_this_call": time.perf_counter() - t0,
    }
    if args.json:
        print(json.dumps(out))
    else:
        w = out["box_m"]
        kind = spec.bounded_by.label
        print(f"specimen n = {spec.n} discs, seed = {args.seed}: e = {out['void_ratio']:.4f}, "
              f"coordination = {out['coordination']:.2f}, {kind} = {w[1]-w[0]:.4f} m x {w[3]-w[2]:.4f} m, "
              f"generated in {out['generation_seconds']:.2f} s (this call {out['seconds_this_call']:.2f} s)")
    return 0
