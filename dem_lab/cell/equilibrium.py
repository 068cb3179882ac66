"""When a stress-controlled stage has arrived: the stress test and the equilibrium test.

Quasi-static control (docs/physics.md, "Stage control"):

* **at target**: both elastic wall stresses (the servo's reading,
  ``WallMeasurements.elastic_wall_stresses``) within ``Fidelity.stress_tol`` of the target,
  ``|sigma - sigma*| <= tol sigma*`` per axis;
* **at equilibrium**: at target, Yade's unbalanced force ratio at most
  ``Fidelity.unbalanced_tol``, and no inertial stress left: the axial contact (Love-Weber) stress
  within ``tol sigma1*`` of the axial wall stress of the same step. Only the axial component:
  with frictionless lateral walls it equals the wall stress exactly at rest, while platen
  friction (end restraint) makes the mean lateral stress differ from the lateral walls' even at
  rest. In a periodic cell (no walls) the same test compares the axial Love-Weber stress with its
  elastic part (``PeriodicMeasurements.axial_rest_gap``): what the contact dashpots carry, which
  vanishes at rest.
"""

from __future__ import annotations


def stresses_at_target(sigma1: float, sigma3: float, target: dict, tol: float) -> bool:
    """``(sigma1, sigma3)`` (kPa) within the relative tolerance ``tol`` of ``target`` (kPa)."""
    return (abs(sigma1 - target["sigma1"]) <= tol * target["sigma1"]
            and abs(sigma3 - target["sigma3"]) <= tol * target["sigma3"])


def at_equilibrium(view, sigma1: float, sigma3: float, target: dict, fidelity) -> bool:
    """The equilibrium test of the module docstring on the reading ``(sigma1, sigma3)`` (kPa) of
    the measurements ``view`` (``CellMeasurements``)."""
    tol = fidelity.stress_tol
    if not stresses_at_target(sigma1, sigma3, target, tol):
        return False
    if view.unbalanced() > fidelity.unbalanced_tol:
        return False
    return view.axial_rest_gap() <= tol * target["sigma1"]
