"""dem-lab: a virtual soil laboratory for wetting-induced collapse (2D DEM with adhesion).

>>> from dem_lab import Specimen, TriaxialCell
>>> cell = TriaxialCell(Specimen.paper(n=800, seed=0))
"""

__version__ = "0.1.0"

from .cell import Fidelity, HookError, RestoreError, StageError, SuctionModel, TriaxialCell  # noqa: E402
from .core import Material, Simulation, SimulationError  # noqa: E402
from .specimen import Specimen  # noqa: E402

__all__ = ["Fidelity", "HookError", "Material", "RestoreError", "Simulation", "SimulationError", "Specimen",
           "StageError", "SuctionModel", "TriaxialCell", "__version__"]

from . import envs as _envs  # noqa: E402,F401  registers Gymnasium ids
