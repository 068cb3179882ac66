"""Allowed ranges of numeric inputs, written once as interval strings.

A bound is ``">0"``, ``">=1"``, ``"<=4"`` or an interval such as ``"(0,1]"`` or ``"[0,90)"``;
``""`` allows any finite value. ``Fidelity.BOUNDS`` and ``Material.BOUNDS`` give their fields'
bounds, which their constructors check and the programme checker (``paths.schema``) reads, so the
API and a programme file accept exactly the same values.
"""

from __future__ import annotations

import math
import re


def within(value: float, bound: str) -> bool:
    """``value`` is finite and satisfies ``bound``."""
    if not math.isfinite(value):
        return False
    if not bound:
        return True
    if bound[0] in "([":
        lo, hi = (float(x) for x in bound[1:-1].split(","))
        ok_lo = value >= lo if bound[0] == "[" else value > lo
        ok_hi = value <= hi if bound[-1] == "]" else value < hi
        return ok_lo and ok_hi
    op, x = re.match(r"(>=|<=|>|<)(.*)", bound).groups()
    x = float(x)
    return {">": value > x, ">=": value >= x, "<": value < x, "<=": value <= x}[op]


def describe(bound: str, unit: str = "") -> str:
    """The requirement as words, e.g. ``must be finite and > 0 kPa`` or ``must be in (0,1]``."""
    u = f" {unit}" if unit and unit != "1" else ""
    if bound[0] in "([":
        return f"must be in {bound}{u}"
    op, x = re.match(r"(>=|<=|>|<)(.*)", bound).groups()
    return f"must be finite and {op} {x}{u}"
