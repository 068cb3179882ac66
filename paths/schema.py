"""The schema of a test programme file (TOML), checked before anything runs (docs/programmes.md).

Every dimensional key names its unit (``p_kPa``, ``P_s_N``, ``suction_kPa``, ``dt_s``); keys
without a unit suffix are dimensionless (``stress_ratio``, ``axial_strain``) or counts. A
problem is reported as ``FILE: KEY.PATH = VALUE: reason``; all problems of a file are collected
into one :class:`ProgrammeError`.

The stage keys map to the :class:`~dem_lab.cell.TriaxialCell` stages of seed section 3.2:
``set_adhesion`` (``P_s``, N, Eq. 5), ``set_suction`` (kPa, Eq. 4 inverted), ``compress``,
``load``, ``hold``, ``wet`` and ``shear``; each kind's keys, units and bounds are declared once, in
``dem_lab.stages``, and :data:`STAGE_KEYS` is built from that declaration.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from dem_lab import bounds
from dem_lab import stages as cell_stages
from dem_lab.bounds import Bound
from dem_lab.cell.fidelity import Fidelity
from dem_lab.core.material import Material
from dem_lab.preparation import PREPARATIONS
from dem_lab.specimen import BOUNDARIES

TEST_PATHS = ("isotropic",) + tuple(cell_stages.SHEAR_PATHS)   # a test's path: isotropic, or its shear's
SCALES = ("quick", "paper")
PRESETS = ("quick", "paper")
EQUILIBRIUM = bounds.EQUILIBRIUM   # stage_duration_s value: end stages at equilibrium
ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")


class ProgrammeError(ValueError):
    """A malformed programme: every problem found, each naming the file, the key path and the value."""

    def __init__(self, file, problems: list[str]):
        self.file = str(file)
        self.problems = list(problems)
        super().__init__("\n".join(f"{self.file}: {p}" for p in self.problems))


class Problems(list):
    """Problems found so far (strings ``KEY.PATH = VALUE: reason``)."""

    def add(self, where: str, value, reason: str) -> None:
        self.append(f"{where} = {_show(value)}: {reason}")

    def missing(self, where: str, reason: str) -> None:
        self.append(f"{where} is missing: {reason}")


def _show(value) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_show(v)}" for k, v in value.items()) + "}"
    if isinstance(value, float):
        return repr(value)
    return repr(value) if isinstance(value, str) else str(value).lower() if isinstance(value, bool) else str(value)


@dataclass(frozen=True)
class Key:
    """One allowed key: its type, unit (the key's suffix), whether required, its bounds (``dem_lab.bounds``)."""

    type: str                 # number, int, str, bool, numbers, number|numbers, duration (s or "equilibrium")
    unit: str = ""            # unit of the value, e.g. "kPa"; "" for strings and counts
    suffix: str = ""          # unit suffix of the key name, e.g. "kPa" in p_kPa
    required: bool = False
    bound: Bound | None = None   # type and range of a number or integer, shared with the lab API
    choices: tuple = ()
    field: str = ""           # target field name (material and fidelity keys)


def check_value(key: Key, value, where: str, problems: Problems):
    """Type and range of one value; returns it (floats as float) or None after adding a problem."""
    t = key.type
    if t == "duration":
        if value == EQUILIBRIUM:
            return value
        why = bounds.refusal(bounds.DURATION_S, value)
        if why:
            return problems.add(where, value, f"{why} of physical time, or \"{EQUILIBRIUM}\"")
        return float(value)
    if t == "str":
        if not isinstance(value, str):
            return problems.add(where, value, "must be a string")
        if key.choices and value not in key.choices:
            return problems.add(where, value, f"must be one of {', '.join(key.choices)}")
        return value
    if t == "bool":
        return value if isinstance(value, bool) else problems.add(where, value, "must be true or false")
    if t == "numbers" or (t == "number|numbers" and isinstance(value, list)):
        if not isinstance(value, list) or not value:
            return problems.add(where, value, f"must be a non-empty list of numbers ({key.unit})")
        out = [check_value(Key("number", key.unit, bound=key.bound), v, f"{where}[{i}]", problems)
               for i, v in enumerate(value)]
        return None if any(v is None for v in out) else out
    if t == "number|numbers" and not bounds.is_number(value):
        return problems.add(where, value, ("a boolean is not a number; " if isinstance(value, bool) else "")
                            + f"must be a number or a list of numbers (in {key.unit})")
    why = bounds.refusal(key.bound, value)
    if why:
        return problems.add(where, value, why)
    return int(value) if key.bound.integer else float(value)


def check_table(table, keys: dict[str, Key], where: str, problems: Problems, what: str,
                skip: tuple = ()) -> dict:
    """Check a TOML table against ``keys``; returns the valid entries (unknown keys reported)."""
    if not isinstance(table, dict):
        problems.add(where, table, f"must be a table ({what})")
        return {}
    out = {}
    for name, value in table.items():
        path = f"{where}.{name}" if where else name
        if name in skip:
            continue
        if name not in keys:
            problems.add(path, value, unknown_key_reason(name, keys, what))
            continue
        v = check_value(keys[name], value, path, problems)
        if v is not None:
            out[name] = v
    for name, key in keys.items():
        if key.required and name not in table:
            unit = f" (in {key.unit})" if key.unit and key.unit != "1" else ""
            problems.missing(f"{where}.{name}" if where else name, f"required for {what}{unit}")
    return out


_UNITS = {"s", "ms", "us", "min", "h", "m", "mm", "cm", "km", "deg", "rad", "N", "kN", "mN", "Pa", "kPa", "MPa",
          "GPa", "psi", "bar", "kg", "g", "N_per_m", "N_per_m2", "N_per_s", "kPa_per_s", "per_s", "per_kPa"}


def _looks_like_unit(text: str) -> bool:
    return text in _UNITS or text.removeprefix("per_") in _UNITS or any(c.isupper() for c in text)


def unknown_key_reason(name: str, keys: dict[str, Key], what: str) -> str:
    """'unknown key' with a hint when the name is an allowed key with the wrong (or no) unit."""
    for k, key in keys.items():
        if key.suffix:
            base = k[: -len(key.suffix) - 1]
            unit = name[len(base) + 1:] if name.startswith(base + "_") else None
            if name == base or (unit and _looks_like_unit(unit)):
                return f"wrong or missing unit in the key name for {what}: write {k} (value in {key.unit})"
    return f"unknown key for {what} (allowed: {', '.join(keys)})"


# ----------------------------------------------------------------------------- tables of keys
# Every number and integer is checked against a dem_lab.bounds.Bound: the same rule the lab API applies.
B = bounds


def _num(bound: Bound, suffix="", required=False, field=""):
    return Key("int" if bound.integer else "number", bound.unit, suffix, required, bound, field=field)


# stage control (docs/programmes.md): a stress-controlled stage ends at equilibrium, or after holding its
# target for stage_duration_s (physical time); replicates = k runs a test on k specimens (seeds seed .. seed+k-1)
DURATION = Key("duration", "s", "s")
REPLICATES = _num(B.REPLICATES)
DURATION_STAGES = tuple(k.name for k in cell_stages.STAGES.values() if cell_stages.DURATION in k.params)
PROGRAMME_KEYS = {"name": Key("str"), "description": Key("str"), "stage_duration_s": DURATION,
                  "replicates": REPLICATES}
# boundary: "walls" (the seed's four walls, the default) or "periodic" (Specimen.paper(boundary="periodic"))
# preparation: "random" (default), "friction" or "moist" (dem_lab.preparation), with the compaction's
# friction and adhesion (defaults: 36 deg and 0 N for friction, Table I and 20 N for moist)
SPECIMEN_KEYS = {"n": _num(B.DISCS), "seed": _num(B.SEED), "e0": _num(B.E0),
                 "boundary": Key("str", choices=BOUNDARIES), "preparation": Key("str", choices=PREPARATIONS),
                 "compaction_friction_deg": _num(Material.BOUNDS["phi_pp_deg"], "deg"),
                 "compaction_P_s_N": _num(B.P_S_N, "N")}
# Material fields (dem_lab.core.Material, seed Table I, values per unit out-of-plane length); their
# bounds are Material.BOUNDS
_MATERIAL_SUFFIX = {"N/m/m": "N_per_m2", "N s/m/m": "Ns_per_m2", "deg": "deg", "kg/m^3": "kg_per_m3", "m": "m"}
MATERIAL_KEYS = {}
for _field, _bound in Material.BOUNDS.items():
    _suffix = _MATERIAL_SUFFIX[_bound.unit]
    _key = _field if _field.endswith("_deg") else f"{_field}_{_suffix}"
    MATERIAL_KEYS[_key] = _num(_bound, _suffix, field=_field)

SUCTION_KEYS = {"a": _num(B.SUCTION_A), "b_per_kPa": _num(B.SUCTION_B_PER_KPA, "per_kPa"),
                "track_void_ratio": Key("bool")}
# Fidelity fields (dem_lab.cell.Fidelity); preset quick() or paper(), the rest overrides; their
# bounds are Fidelity.BOUNDS. A field's key is its name, or the name with its unit suffix:
_FIDELITY_KEY = {"dt": ("dt_s", "s"), "servo_interval": ("servo_interval_steps", "steps"),
                 "record_interval": ("record_interval_steps", "steps")}
FIDELITY_KEYS = {"preset": Key("str", choices=PRESETS)}
for _field, _bound in Fidelity.BOUNDS.items():
    _key, _suffix = _FIDELITY_KEY.get(_field, (_field, ""))
    FIDELITY_KEYS[_key] = _num(_bound, _suffix, field=_field)
SCALE_TABLES = {"specimen": SPECIMEN_KEYS, "material": MATERIAL_KEYS, "fidelity": FIDELITY_KEYS,
                "suction_model": SUCTION_KEYS}
TOP_KEYS = ("programme", *SCALE_TABLES, "scale", "test")

TEST_KEYS = {
    "id": Key("str", required=True),
    "figures": Key("str", required=True),
    "description": Key("str"),
    "seed": _num(B.SEED),
    "path": Key("str", choices=TEST_PATHS),
    "initial_P_s_N": _num(B.P_S_N, "N"),
    "wet_p_kPa": _num(B.STRESS_KPA, "kPa"),
    "wet_stress_ratio": _num(B.STRESS_RATIO),
    "stage_duration_s": DURATION,
    "replicates": REPLICATES,
}
TEST_SPECIAL = ("sweep", "stages")


def stage_key(param: cell_stages.Param) -> Key:
    """The programme key of a stage parameter declared in ``dem_lab.stages``."""
    if param.type == "duration":
        return DURATION
    if param.type == "str":
        return Key("str", required=param.required, choices=param.choices)
    if param.type:
        return Key(param.type, param.bound.unit, param.suffix, param.required, param.bound)
    return _num(param.bound, param.suffix, param.required)


STAGE_KEYS = {k.name: {p.key: stage_key(p) for p in k.params} for k in cell_stages.STAGES.values()}


def check_stage(stage, where: str, problems: Problems) -> dict | None:
    """One ``{stage = KIND, ...}`` table -> ``{"stage": KIND, key: value, ...}`` or None."""
    if not isinstance(stage, dict):
        problems.add(where, stage, "a stage must be a table like {stage = \"compress\", p_kPa = 98}")
        return None
    kind = stage.get("stage")
    if kind is None:
        problems.missing(f"{where}.stage", f"the stage kind, one of {', '.join(STAGE_KEYS)}")
        return None
    if not isinstance(kind, str) or kind not in STAGE_KEYS:
        problems.add(f"{where}.stage", kind, f"unknown stage (allowed: {', '.join(STAGE_KEYS)})")
        return None
    n = len(problems)
    out = check_table(stage, STAGE_KEYS[kind], where, problems, f"a '{kind}' stage", skip=("stage",))
    return {"stage": kind, **out} if len(problems) == n else None


def check_sequence(stages: list[dict], test: dict, where: str, problems: Problems) -> dict:
    """Check the stage order as the cell will see it; infer the result attrs (docs/results.md).

    Returns ``path``, ``initial_P_s`` (N, None when set by suction at run time), ``wet_p`` (kPa)
    and ``wet_stress_ratio`` (1) of the first wetting (None when only known at run time).
    """
    mode, bond, target = None, 0.0, None       # target: (sigma1, sigma3) kPa, "unknown" after shear
    initial, paths, first_wet = None, [], None
    for i, st in enumerate(stages):
        at, kind = f"{where}.stages[{i}]", st["stage"]
        if cell_stages.STAGES[kind].sets_bond:
            value = st.get("P_s_N", st.get("suction_kPa"))
            if mode is None:
                initial = value if kind == "set_adhesion" else None
            mode, bond = ("adhesion" if kind == "set_adhesion" else "suction"), value
            continue
        if kind == "compress":
            p = st["p_kPa"][-1] if isinstance(st["p_kPa"], list) else st["p_kPa"]
            target = (p, p)
            continue
        if kind == "load":
            target = (st["sigma1_kPa"], st["sigma3_kPa"])
            continue
        if target is None:
            problems.add(f"{at}.stage", kind, "needs a stress state first: put a compress (or load) stage before it")
            continue
        if kind in ("hold", "shear"):
            paths.append(st["path"])
            for other in ("p_kPa", "sigma3_kPa"):   # the stress the path holds, and no other
                if other in st and cell_stages.PATH_STRESS[st["path"]] != other.removesuffix("_kPa"):
                    problems.add(f"{at}.{other}", st[other], f"does not apply on path {st['path']}")
        if kind == "hold":
            r, known = st["stress_ratio"], target != "unknown"
            if st["path"] == "constant_p":
                p = st.get("p_kPa", 0.5 * (target[0] + target[1]) if known else None)
                target = "unknown" if p is None else (2 * p * r / (1 + r), 2 * p / (1 + r))
            else:
                s3 = st.get("sigma3_kPa", target[1] if known else None)
                target = "unknown" if s3 is None else (r * s3, s3)
        elif kind == "shear":
            target = "unknown"
        elif kind == "wet":
            if bond <= 0.0:
                problems.add(f"{at}.stage", kind, "nothing to release: set a positive P_s_N (set_adhesion) or "
                             "suction_kPa (set_suction) before wetting")
            rate = [k for k in ("rate_N_per_s", "rate_kPa_per_s") if k in st]
            if rate and "increments" in st:
                problems.add(f"{at}.{rate[0]}", st[rate[0]], "give either increments or a rate, not both")
            want = {"adhesion": "rate_N_per_s", "suction": "rate_kPa_per_s"}.get(mode)
            for k in rate:
                if k != want:
                    problems.add(f"{at}.{k}", st[k], f"wrong unit for the release rate in {mode} mode: write {want}")
            if first_wet is None:
                first_wet = target
            bond = 0.0
    path = test.get("path")
    if path is None:
        if len(set(paths)) > 1:
            problems.add(f"{where}.stages", "...", "the stages use both stress paths: state the test's path")
        path = paths[0] if paths else "isotropic"
    elif path not in (set(paths) or {"isotropic"}):   # a stated path must agree with the stages
        problems.add(f"{where}.path", path, f"the stages give {' and '.join(dict.fromkeys(paths)) or 'isotropic'}")
    attrs = {"path": path, "initial_P_s": initial if mode else 0.0, "wet_p": None, "wet_stress_ratio": None}
    if first_wet not in (None, "unknown"):
        if path == "isotropic":
            attrs["wet_p"] = 0.5 * (first_wet[0] + first_wet[1])
        else:
            attrs["wet_stress_ratio"] = first_wet[0] / first_wet[1]
    for key, name, unit in (("initial_P_s_N", "initial_P_s", "N"), ("wet_p_kPa", "wet_p", "kPa"),
                            ("wet_stress_ratio", "wet_stress_ratio", "")):
        if key not in test:
            continue
        stated, inferred = test[key], attrs[name]
        if key == "initial_P_s_N" and mode == "suction":
            problems.add(f"{where}.{key}", stated, "the test sets suction: its initial P_s is measured by the run")
        elif name.startswith("wet") and first_wet is None:
            problems.add(f"{where}.{key}", stated, "the test has no wet stage")
        elif key == "wet_p_kPa" and path != "isotropic":
            problems.add(f"{where}.{key}", stated, f"a {path} test states wet_stress_ratio, not wet_p_kPa")
        elif key == "wet_stress_ratio" and path == "isotropic":
            problems.add(f"{where}.{key}", stated, "an isotropic test states wet_p_kPa, not wet_stress_ratio")
        elif inferred is not None and not math.isclose(stated, inferred, rel_tol=1e-9, abs_tol=1e-12):
            problems.add(f"{where}.{key}", stated, f"the stages give {inferred:g} {unit}".rstrip())
        else:
            attrs[name] = stated
    return attrs
