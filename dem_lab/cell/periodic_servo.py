"""The servo of a periodic cell: stress control through the cell's strain rates (docs/physics.md,
"Periodic cell").

A periodic cell has no walls; the cell deforms by its velocity gradient ``L`` (``core.periodic``).
The servo sets the diagonal of ``L`` (``cell_grad``; the off-diagonal stays zero: no shear of the
cell, no rotation) by the walls' law (``servo.WallServo``, same gains, caps, integral term,
feed-forward under strain-rate shear and smoothing), read through an equivalence: a side of length
``l`` that compresses at the strain rate ``-L_ii`` is a pair of walls moving inward at
``v = -L_ii l / 2`` each (``servo.inward_speed``; back with ``servo.strain_rate``). What differs:

* the reading is the Love-Weber stress of the elastic contact forces over the cell
  (``PeriodicMeasurements.servo_stresses``), where the walls' is the wall springs';
* the dashpot term ``C`` of the law counts the particle-particle normal dashpots ``eta_N t`` of the
  touching pairs that reach across the cell's edge normal to the axis (the pairs a wall there would
  cut, ``PeriodicMeasurements.cut_pairs``) where the walls' counts the wall contacts' ``eta'_N t``.
"""

from __future__ import annotations

import math

from .servo import WallServo, inward_speed, slaved_width, strain_rate


class PeriodicServo(WallServo):
    """The servo of a periodic cell (module docstring); ``measure`` is the cell's
    ``PeriodicMeasurements`` (for the pairs across the edges)."""

    def __init__(self, fidelity, material, d_mean: float, measure):
        super().__init__(fidelity, material, d_mean)
        self.measure = measure

    def update(self, sim, sigma1: float, sigma3: float, sigma1_target: float, axial_rate, lateral) -> None:
        """Set the diagonal of ``sim.cell_grad`` from the reading ``(sigma1, sigma3)`` (kPa); the
        arguments as ``WallServo.update``."""
        if lateral[0] == "epsv":
            return self.slave_lateral(sim, axial_rate, lateral[1])
        width, height = sim.cell_h[0, 0], sim.cell_h[1, 1]
        grad = sim.cell_grad
        c_pp = self.dashpot()
        cut = self.measure.cut_pairs()
        v3, v1 = self.inward_speeds(
            sim, (width, height), (c_pp * max(1, cut[0]), c_pp * max(1, cut[1])),
            (inward_speed(-grad[0, 0], width), inward_speed(-grad[1, 1], height)),
            sigma1, sigma3, sigma1_target, axial_rate, lateral)
        grad[:, :] = 0.0
        grad[0, 0] = -strain_rate(v3, width)
        grad[1, 1] = -strain_rate(v1, height)

    def dashpot(self) -> float:
        """The dashpot ``C`` (N s/m) of one contact of the servo law: a pair's normal ``eta_N t``."""
        return self.material.pair_law().etan

    def compiles(self, sim) -> bool:
        """The compiled loop measures the area of a rectangular cell (``core.servo_loop``), the shape
        this servo keeps (no shear of the cell)."""
        return sim.cell_h[0, 1] == 0.0 and sim.cell_h[1, 0] == 0.0

    def slave_lateral(self, sim, axial_rate: float, hold) -> None:
        """``L_yy = -axial_rate``; ``L_xx`` such that at the end of the servo interval (the cell's
        sides grow by ``exp(L_ii t)``, ``core.periodic.expm2``) the width is ``servo.slaved_width``
        of the height then: ``eps_v`` stays at ``hold[0]``."""
        span = self.fidelity.servo_interval * sim.dt
        width, height = sim.cell_h[0, 0], sim.cell_h[1, 1]
        grad = sim.cell_grad
        grad[:, :] = 0.0
        grad[1, 1] = -axial_rate
        grad[0, 0] = math.log(slaved_width(hold, height * math.exp(-axial_rate * span)) / width) / span

    def stop(self, sim) -> None:
        """Stop the cell's deformation (the end of a stage)."""
        sim.cell_grad[:] = 0.0

    def strain_isotropic(self, sim, rate: float) -> None:
        """Both sides of the cell compress at the strain rate ``rate`` (1/s): ``L = -rate I``."""
        sim.cell_grad[:, :] = 0.0
        sim.cell_grad[0, 0] = sim.cell_grad[1, 1] = -rate
