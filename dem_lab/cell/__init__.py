"""The virtual triaxial cell: servo walls, stages, suction -> P_s, records (xarray)."""

from ..validation import RestoreError
from .fidelity import Fidelity
from .hooks import CellView
from .suction import SuctionModel, adhesive_force, bonding_stress
from .triaxial import PATHS, HookError, StageError, TriaxialCell

__all__ = ["PATHS", "CellView", "Fidelity", "HookError", "RestoreError", "StageError", "SuctionModel", "TriaxialCell",
           "adhesive_force", "bonding_stress"]
