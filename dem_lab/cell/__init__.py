"""The virtual triaxial cell: servo walls, stages, suction -> P_s, records (xarray)."""

from .fidelity import Fidelity
from .suction import SuctionModel, adhesive_force, bonding_stress
from .triaxial import PATHS, StageError, TriaxialCell

__all__ = ["PATHS", "Fidelity", "StageError", "SuctionModel", "TriaxialCell", "adhesive_force", "bonding_stress"]
