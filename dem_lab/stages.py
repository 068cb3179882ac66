"""The stage kinds of the cell, each declared once (docs/architecture.md, "A stage kind").

A :class:`StageKind` names everything the layers need to know about a kind of stage:

* its parameters (:class:`Param`): the programme key (unit suffix in the name, docs/programmes.md),
  the keyword of the ``TriaxialCell`` method it feeds, and its bound (``dem_lab.bounds``), which the
  cell and the programme checker both apply;
* its servo programme (``controls``): how the servo drives the boundary during the stage;
* its end reasons (``end_reasons``, explained in :data:`END_REASONS`), which the records carry;
* what it means to the other layers: whether it sets the bond (``sets_bond``: the runner's
  initial ``P_s``), whether lab CSV may name it (``lab``, ``reports/labdata.py``), and the label a
  programme gives it (``label``).

The cell's methods (``cell/triaxial.py``), the programme schema and its translation
(``paths/schema.py``, ``paths/programme.py``), the runner (``paths/runner.py``), the lab-CSV reader
(``reports/labdata.py``) and the records (``cell/records.py``) read :data:`STAGES`;
``tests/test_stages.py`` ties each side to it.
"""

from __future__ import annotations

from dataclasses import dataclass

from . import bounds
from .bounds import Bound

#: What ends a stage: the value of the records' ``end_reason`` (docs/results.md) and what it means.
END_REASONS = {
    "set": "",
    "equilibrium": "",
    "duration": "",
    "duration_off_target": "",
    "strain": "",
    "stress": "a constant-rate compress reached its p",
    "step_limit": "",
    "failed": "",
    "hook_error": "",
}
#: End reasons any stepping stage can meet (the step limit, a DEM failure, a user hook that raised).
ANY_STAGE_ENDS = ("step_limit", "failed", "hook_error")

#: Servo programmes (``StageKind.controls``): how the boundary moves during the stage.
CONTROLS = {
    "none": "no DEM steps: the stage sets a value and records it",
    "stress": "both axes servo to the target stresses (cell/servo.py)",
    "isotropic_rate": "both axes strain at one constant rate, no stress feedback",
    "axial_rate": "the axial strain rate is prescribed; the lateral axis follows the stage's path",
}

#: Stress paths of ``hold`` (its target stresses) and ``shear`` -> what the lateral axis holds:
#: ``p`` (``sigma3 = 2 p - sigma1``), ``sigma3``, or ``epsv`` (the lateral strain slaved so that
#: ``eps_v = eps1 + eps3`` stays at its value at the stage's start: constant-volume shear).
HOLD_PATHS = ("constant_p", "constant_sigma3")
SHEAR_PATHS = {"constant_p": "p", "constant_sigma3": "sigma3", "constant_volume": "epsv"}
#: The stress each path holds, as the cell's keyword (``p`` or ``sigma3``); None: no stress is held.
PATH_STRESS = {"constant_p": "p", "constant_sigma3": "sigma3", "constant_volume": None}


@dataclass(frozen=True)
class Param:
    """One parameter of a stage kind: programme key ``key`` -> cell keyword ``arg``.

    ``type`` is ``""`` (a number or an integer, as ``bound`` says), ``"str"`` (one of ``choices``),
    ``"number|numbers"``, ``"numbers"`` or ``"duration"`` (s of physical time, or "equilibrium").
    ``arg`` is None for a key the programme uses and the cell never sees (``via_kPa``).
    """

    key: str
    arg: str | None
    bound: Bound | None = None
    suffix: str = ""
    required: bool = False
    type: str = ""
    choices: tuple = ()

    def check(self, value, name: str | None = None):
        """``value`` checked against the bound; the error names ``name`` (default the cell keyword)."""
        return self.bound.check(name or self.arg, value)


#: The stage control of the stress-controlled stages: to equilibrium, or held for a duration.
DURATION = Param("stage_duration_s", "duration", suffix="s", type="duration")


@dataclass(frozen=True)
class StageKind:
    """One kind of stage (module docstring)."""

    name: str
    summary: str
    params: tuple[Param, ...]
    controls: tuple[str, ...]
    end_reasons: tuple[str, ...]
    sets_bond: bool = False
    lab: bool = False
    label: tuple[str, ...] = ()   # programme label: segments formatted with the stage's keys; a
    #                               segment naming a key the stage lacks is left out

    def param(self, key: str) -> Param:
        """The parameter of programme key ``key``."""
        for p in self.params:
            if p.key == key:
                return p
        raise KeyError(f"{self.name} has no key {key!r}")

    def arg(self, arg: str) -> Param:
        """The (first) parameter that feeds the cell keyword ``arg``."""
        for p in self.params:
            if p.arg == arg:
                return p
        raise KeyError(f"{self.name} has no argument {arg!r}")

    @property
    def args(self) -> tuple[str, ...]:
        """The cell method's keywords, in declaration order, each once."""
        return tuple(dict.fromkeys(p.arg for p in self.params if p.arg))

    @property
    def ends(self) -> tuple[str, ...]:
        """Every end reason the stage's records can carry."""
        return self.end_reasons + (ANY_STAGE_ENDS if self.controls != ("none",) else ())


B = bounds
_HELD = ("equilibrium", "duration", "duration_off_target")


def _stress(key: str, arg: str, required: bool = False) -> Param:
    return Param(key, arg, B.STRESS_KPA, "kPa", required)


#: Every stage kind, in the order the programme schema lists them.
STAGES: dict[str, StageKind] = {k.name: k for k in (
    StageKind("set_adhesion", "set the adhesive force P_s (N) directly (the paper's mode, seed Eq. 5)",
              (Param("P_s_N", "p_s", B.P_S_N, "N", True),), ("none",), ("set",), sets_bond=True,
              label=("set_adhesion P_s = {P_s_N} N",)),
    StageKind("set_suction", "set the matric suction (kPa): P_s from Eq. 4 inverted",
              (Param("suction_kPa", "suction", B.SUCTION_KPA, "kPa", True),), ("none",), ("set",),
              sets_bond=True, lab=True, label=("set_suction s = {suction_kPa} kPa",)),
    StageKind("compress", "isotropic compression to p (kPa), held, or at a constant inertial number",
              (Param("p_kPa", "p", B.STRESS_KPA, "kPa", True, "number|numbers"),
               Param("via_kPa", None, B.STRESS_KPA, "kPa", type="numbers"),
               Param("inertial_number", "inertial_number", B.INERTIAL_NUMBER), DURATION),
              ("stress", "isotropic_rate"), _HELD + ("stress",), lab=True,
              label=("compress p = {p_kPa} kPa", " at I = {inertial_number}")),
    StageKind("load", "servo to the net stresses sigma1, sigma3 (kPa) and hold them",
              (_stress("sigma1_kPa", "sigma1", True), _stress("sigma3_kPa", "sigma3", True), DURATION),
              ("stress",), _HELD, label=("load sigma1 = {sigma1_kPa}, sigma3 = {sigma3_kPa} kPa",)),
    StageKind("hold", "load along a stress path to a principal stress ratio and hold it",
              (Param("stress_ratio", "stress_ratio", B.STRESS_RATIO, required=True),
               Param("path", "path", required=True, type="str", choices=HOLD_PATHS),
               _stress("p_kPa", "p"), _stress("sigma3_kPa", "sigma3"), DURATION),
              ("stress",), _HELD, lab=True, label=("hold ratio {stress_ratio} ({path})",)),
    StageKind("wet", "release P_s (or suction) to zero in increments or at a rate, at the stress state",
              (Param("increments", "increments", B.WET_INCREMENTS),
               Param("rate_N_per_s", "rate", B.RELEASE_RATE_N_PER_S, "N_per_s"),
               Param("rate_kPa_per_s", "rate", B.RELEASE_RATE_KPA_PER_S, "kPa_per_s"), DURATION),
              ("stress",), _HELD, lab=True, label=("wet", " in {increments} increments")),
    StageKind("shear", "strain-controlled shear to an axial strain on a path",
              (Param("path", "path", required=True, type="str", choices=tuple(SHEAR_PATHS)),
               Param("axial_strain", "axial_strain", B.AXIAL_STRAIN, required=True),
               _stress("p_kPa", "p"), _stress("sigma3_kPa", "sigma3"),
               Param("strain_rate_per_s", "strain_rate", B.STRAIN_RATE_PER_S, "per_s")),
              ("axial_rate",), ("strain",), lab=True, label=("shear {path} +{axial_strain}",)),
)}

#: The kinds that set the bond (their records hold the test's initial ``P_s``).
BOND_STAGES = tuple(k.name for k in STAGES.values() if k.sets_bond)


def kind(name: str) -> StageKind:
    """The stage kind ``name``; a ValueError naming the kinds for any other."""
    if name not in STAGES:
        raise ValueError(f"stage = {name!r}: must be one of {tuple(STAGES)}")
    return STAGES[name]


def check(stage: str, arg: str, value, name: str | None = None):
    """``value`` of the cell keyword ``arg`` of ``stage``, checked against its declared bound."""
    return STAGES[stage].arg(arg).check(value, name)


def end_reason_text() -> str:
    """The end reasons with their notes, for the records' ``end_reason`` long name."""
    return ", ".join(f"{r} ({note})" if note else r for r, note in END_REASONS.items())
