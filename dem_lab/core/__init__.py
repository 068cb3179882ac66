"""Numba DEM kernels and the Simulation that drives them (no stages, no I/O)."""

from .material import DEFAULT_THICKNESS, PAPER_R_M, Material
from .parallel import threading_layer, threads
from .simulation import Simulation, SimulationError, critical_time_step

__all__ = ["DEFAULT_THICKNESS", "PAPER_R_M", "Material", "Simulation", "SimulationError", "critical_time_step",
           "threading_layer", "threads"]
