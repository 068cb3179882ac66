"""dem-lab: a virtual soil laboratory for wetting-induced collapse (2D DEM with adhesion).

>>> from dem_lab import Specimen, TriaxialCell
>>> cell = TriaxialCell(Specimen.paper(n=800, seed=0))

The names below load their layer on first use, so ``import dem_lab`` loads neither Gymnasium nor
matplotlib; ``import dem_lab.envs`` registers the Gymnasium ids (``dem_lab/WettingPath-v0``). Where
Gymnasium is loaded already (``gymnasium.make("dem_lab:dem_lab/WettingPath-v0")`` imports this package
by its prefix), ``import dem_lab`` registers them too, which costs nothing more.
"""

import sys

__version__ = "0.1.0"

#: public name -> the module that defines it (imported on first access)
_LAZY = {
    "Fidelity": "cell", "HookError": "cell", "RestoreError": "cell", "StageError": "cell", "SuctionModel": "cell",
    "TriaxialCell": "cell",
    "Material": "core", "Simulation": "core", "SimulationError": "core",
    "Specimen": "specimen",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["Fidelity", "HookError", "Material", "RestoreError", "Simulation", "SimulationError", "Specimen",
           "StageError", "SuctionModel", "TriaxialCell", "__version__"]

if "gymnasium" in sys.modules:
    from . import envs as _envs  # noqa: E402,F401  registers the Gymnasium ids (module docstring)
