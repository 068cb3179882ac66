"""Compilation options shared by every step kernel of the core.

``kernel`` is ``numba.njit`` with the options below, so all kernels that must agree bit for bit
(the step kernel ``stepping.run_steps`` on any number of disc ranges, the batched kernel, the
plain reference of the tests) are compiled alike:

* ``cache=True``: compiled once, reused by later processes;
* ``error_model="numpy"``: no Python-style zero-division checks (a zero distance is excluded by
  the contact test before any division);
* ``fastmath=FASTMATH``: fused multiply-add (``contract``, most of the gain) and reciprocal
  multiplication (``arcp``) only. The kernels test ``math.isfinite`` to stop a blown-up run at
  the failing step and disc; ``nnan``/``ninf`` would let the compiler delete that test, and
  ``reassoc`` with ``nsz`` already folds it (a NaN position went undetected with Numba 0.68;
  ``tests/test_hard_cases.py`` checks every degree of freedom), so those stay off.

Numba's cache is keyed on the source file of each kernel, not on this module: after changing
the options here, clear the cache (``__pycache__/*.nbi``, ``*.nbc``) or the old code is loaded.

These options raise the step rate (docs/benchmarks.md, "Kernel"); results change at round-off
level only (last-bit differences grow chaotically over many steps, as any change of summation
order does).
"""

from __future__ import annotations

from functools import partial

from numba import njit

FASTMATH = frozenset({"contract", "arcp"})

kernel = partial(njit, cache=True, error_model="numpy", fastmath=set(FASTMATH))
