"""dem-lab: a virtual soil laboratory for wetting-induced collapse (2D DEM with adhesion)."""

__version__ = "0.1.0"
