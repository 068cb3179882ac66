"""Compilation options shared by every step kernel of the core, and a disk cache that cannot go stale.

``kernel`` is ``numba.njit`` with the options below, so all kernels that must agree bit for bit
(the step kernel ``stepping.run_steps`` on any number of disc ranges, the batched kernel, the
plain reference of the tests) are compiled alike:

* ``cache=True``: compiled once, reused by later processes (in :data:`CACHE_DIR`, below);
* ``error_model="numpy"``: no Python-style zero-division checks (a zero distance is excluded by
  the contact test before any division);
* ``fastmath=FASTMATH``: fused multiply-add (``contract``, most of the gain) and reciprocal
  multiplication (``arcp``) only. The kernels test ``math.isfinite`` to stop a blown-up run at
  the failing step and disc; ``nnan``/``ninf`` would let the compiler delete that test, and
  ``reassoc`` with ``nsz`` already folds it (a NaN position went undetected with Numba 0.68;
  ``tests/test_hard_cases.py`` checks every degree of freedom), so those stay off.

The cache. Numba keys each cached kernel on its own source file only, so after an edit of a module
that a kernel inlines (``periodic.minimum_image`` into ``contact_law.pair_contact``, say) a warm
cache hands back the old machine code, which may no longer fit the arrays it is given (a segfault).
:data:`CACHE_DIR` therefore holds one directory per content of the core's sources (a hash of every
``dem_lab/core/*.py``, this module's options included): an edit anywhere in the core starts an
empty cache and the kernels compile again. Its parent is Numba's own cache directory when the user
set one (``NUMBA_CACHE_DIR``), the user's cache directory otherwise. Directories of earlier sources
are left behind; delete them at will.

These options raise the step rate (docs/benchmarks.md, "Kernel"); results change at round-off
level only (last-bit differences grow chaotically over many steps, as any change of summation
order does).
"""

from __future__ import annotations

import hashlib
import os
from functools import partial
from pathlib import Path

import numba
from numba import njit

FASTMATH = frozenset({"contract", "arcp"})


def sources_hash(folder: Path = Path(__file__).parent) -> str:
    """A hash of the names and contents of the Python sources in ``folder`` (the core)."""
    digest = hashlib.sha256()
    for path in sorted(folder.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def cache_parent() -> Path:
    """Where the per-hash cache directories live: ``NUMBA_CACHE_DIR`` if set, else the user's cache
    directory (``XDG_CACHE_HOME``, default ``~/.cache``) under ``dem-lab``."""
    if numba.config.CACHE_DIR:
        return Path(numba.config.CACHE_DIR)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dem-lab"


#: the compiled kernels of these core sources (module docstring)
CACHE_DIR = cache_parent() / f"core-{sources_hash()}"


def kernel(fn=None, **options):
    """``numba.njit`` with the options of the module docstring and its cache in :data:`CACHE_DIR`;
    ``@kernel`` or ``@kernel(inline="always")``, ``@kernel(parallel=True)``, ...; ``@kernel(fastmath=False)``
    for code that must give the bits of the same arithmetic in Python (``servo_loop``: no fused multiply-add).

    Numba fixes a kernel's cache directory when the decorator runs, from ``numba.config.CACHE_DIR``;
    it is set for that moment only, so other code's caches stay where their users put them."""
    if fn is None:
        return partial(kernel, **options)
    user_dir = numba.config.CACHE_DIR
    numba.config.CACHE_DIR = str(CACHE_DIR)
    try:
        options.setdefault("fastmath", set(FASTMATH))
        return njit(cache=True, error_model="numpy", **options)(fn)
    finally:
        numba.config.CACHE_DIR = user_dir
