"""Declarative test programmes for the virtual cell (seed section 3.2, figures 6-10).

A programme (TOML, docs/programmes.md) lists tests; each test is an ordered list of cell stages
(``set_adhesion`` / ``set_suction``, ``compress``, ``load``, ``hold``, ``wet``, ``shear``) with the
units in the key names. ``dem-lab run`` checks the whole file first, then runs every test into
``DIR/<test_id>.nc`` with ``DIR/manifest.json``; ``dem-lab resume DIR`` continues an interrupted run.

>>> from dem_lab.paths import load_programme, run_programme, open_run
>>> prog = load_programme("paths/quick.toml", scale="quick")
>>> run_programme(prog, "runs/quick", workers=2)          # doctest: +SKIP
>>> ds = open_run("runs/quick")                           # doctest: +SKIP
"""

from .programme import Programme, Stage, TestSpec, load_programme, parse_programme, validate_file
from .runner import resume_programme, run_programme, run_test
from .schema import ProgrammeError
from .sweep import open_run, open_sweep

__all__ = ["Programme", "ProgrammeError", "Stage", "TestSpec", "load_programme", "open_run", "open_sweep",
           "parse_programme", "resume_programme", "run_programme", "run_test", "validate_file"]
