"""A test programme: a TOML file of tests, each an ordered list of cell stages (docs/programmes.md).

A programme scripts the virtual cell as a technician scripts a suction-controlled triaxial cell
(seed section 3.2): the same specimen recipe, material and numerics for every test, then per
test ``set_adhesion`` / ``set_suction``, ``compress``, ``hold``, ``wet``, ``shear``. Two scales
share one file: ``quick`` (a few hundred discs, ``Fidelity.quick()``) and ``paper`` (5443 discs,
``Fidelity.paper()``), selected by ``[scale.quick]`` / ``[scale.paper]`` tables that override the
base ``[specimen]``, ``[material]``, ``[fidelity]`` and ``[suction_model]`` tables.
:func:`load_programme` checks the whole file (both scales) before anything runs.
"""

from __future__ import annotations

import json
import re
import tomllib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from dem_lab import bounds
from dem_lab import stages as cell_stages
from dem_lab.cell import Fidelity, SuctionModel
from dem_lab.core import Material
from dem_lab.specimen import PAPER_E0, PAPER_N

from . import schema
from .schema import EQUILIBRIUM, Problems, ProgrammeError
from .sweep import expand, fmt

#: Built-in specimen size of each scale when no table gives ``n`` (discs).
SCALE_N = {"quick": 600, "paper": PAPER_N}


@dataclass(frozen=True)
class Stage:
    """One cell stage: the :class:`~dem_lab.cell.TriaxialCell` method and its keyword arguments
    in the cell's units (kPa, N, 1, 1/s)."""

    kind: str
    kwargs: dict
    label: str


@dataclass(frozen=True)
class TestSpec:
    """One test after sweep expansion: its stages and the result attrs of docs/results.md."""

    test_id: str
    seed: int
    stages: tuple[Stage, ...]
    attrs: dict                                 # figures, path, initial_P_s, wet_p, wet_stress_ratio
    sweep: dict = field(default_factory=dict)   # grid point this test comes from
    table: dict = field(default_factory=dict)   # the test's TOML table (expanded)


@dataclass(frozen=True)
class Programme:
    """A checked programme at one scale."""

    name: str
    file: str
    text: str
    scale: str
    specimen: dict          # n (discs), e0 (1), seed (default of the tests), boundary (only if "periodic")
    material: Material
    fidelity: Fidelity
    suction_model: SuctionModel
    track_void_ratio: bool
    tests: tuple[TestSpec, ...]

    def test(self, test_id: str) -> TestSpec:
        for t in self.tests:
            if t.test_id == test_id:
                return t
        raise KeyError(test_id)

    def task(self, test: TestSpec, out) -> dict:
        """Everything a worker needs to run ``test`` into directory ``out`` (plain, picklable)."""
        return {
            "out": str(out), "test_id": test.test_id, "programme": self.name, "scale": self.scale,
            "programme_file": Path(self.file).name,
            "specimen": {**self.specimen, "seed": test.seed},
            "material": asdict(self.material),
            "fidelity": asdict(self.fidelity),
            "suction_model": {"a": self.suction_model.a, "b": self.suction_model.b},
            "track_void_ratio": self.track_void_ratio,
            "stage_duration": test.attrs["stage_duration"],
            "stages": [(s.kind, s.kwargs, s.label) for s in test.stages],
            "attrs": dict(test.attrs), "sweep": dict(test.sweep),
            "test_json": json.dumps(test.table, sort_keys=False),
        }


def load_programme(path, scale: str = "quick") -> Programme:
    """Read and check a programme file; raises :class:`ProgrammeError` naming file, key and value."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ProgrammeError(path, [f"cannot read the programme file ({exc.strerror})"]) from exc
    except UnicodeDecodeError as exc:
        raise ProgrammeError(path, [f"not UTF-8 text (byte {exc.object[exc.start]:#04x} at offset {exc.start}); "
                                    "a programme is a TOML file in UTF-8"]) from exc
    return parse_programme(text, str(path), scale)


def parse_programme(text: str, file: str = "<programme>", scale: str = "quick") -> Programme:
    """Check ``text`` (TOML) at both scales and build the programme at ``scale``. A leading byte order
    mark (U+FEFF, which some editors write at the start of UTF-8 files) is dropped."""
    text = text.removeprefix("\ufeff")
    if scale not in schema.SCALES:
        raise ProgrammeError(file, [f"scale = {scale!r}: must be one of {', '.join(schema.SCALES)}"])
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProgrammeError(file, [f"not valid TOML: {exc}"]) from exc
    except RecursionError as exc:
        raise ProgrammeError(file, ["not a programme: arrays or tables nested too deeply"]) from exc
    problems = Problems()
    for key, value in doc.items():
        if key not in schema.TOP_KEYS:
            problems.add(key, value, f"unknown top-level key (allowed: {', '.join(schema.TOP_KEYS)})")
    head = schema.check_table(doc.get("programme", {}), schema.PROGRAMME_KEYS, "programme", problems,
                              "the [programme] table")
    base = {name: schema.check_table(doc.get(name, {}), keys, name, problems, f"the [{name}] table")
            for name, keys in schema.SCALE_TABLES.items()}
    scales = {}
    raw_scales = doc.get("scale", {})
    if not isinstance(raw_scales, dict):
        problems.add("scale", raw_scales, "must be a table of [scale.quick] / [scale.paper] tables")
        raw_scales = {}
    for name, table in raw_scales.items():
        if name not in schema.SCALES:
            problems.add(f"scale.{name}", table, f"unknown scale (allowed: {', '.join(schema.SCALES)})")
            continue
        if not isinstance(table, dict):
            problems.add(f"scale.{name}", table, "must be a table")
            continue
        for sub, value in table.items():
            if sub not in schema.SCALE_TABLES:
                problems.add(f"scale.{name}.{sub}", value,
                             f"unknown key for a scale (allowed: {', '.join(schema.SCALE_TABLES)})")
        scales[name] = {sub: schema.check_table(table.get(sub, {}), keys, f"scale.{name}.{sub}", problems,
                                                f"the [scale.{name}.{sub}] table")
                        for sub, keys in schema.SCALE_TABLES.items()}
    settings = {s: _settings(s, base, scales.get(s, {}), problems) for s in schema.SCALES}
    tests = _tests(doc, settings[scale]["specimen"]["seed"], head, problems)
    if problems:
        raise ProgrammeError(file, list(dict.fromkeys(problems)))
    name = head.get("name") or Path(file).stem
    return Programme(name=name, file=file, text=text, scale=scale, tests=tuple(tests), **settings[scale])


def _settings(scale: str, base: dict, over: dict, problems: Problems) -> dict:
    """Merge base tables with the scale's tables (scale wins) and build Material, Fidelity, model."""
    merged = {k: {**base[k], **over.get(k, {})} for k in schema.SCALE_TABLES}
    sp = merged["specimen"]
    specimen = {"n": sp.get("n", SCALE_N[scale]), "seed": sp.get("seed", 0), "e0": sp.get("e0", PAPER_E0)}
    if sp.get("boundary", "walls") == "periodic":   # walled programmes keep the specimen dict they had
        specimen["boundary"] = "periodic"
    if sp.get("preparation", "random") != "random":  # so do random-assembly programmes
        specimen["preparation"] = sp["preparation"]
    for key, name in (("compaction_friction_deg", "compaction_friction_deg"), ("compaction_P_s_N", "compaction_P_s")):
        if key in sp:
            if specimen.get("preparation", "random") == "random":
                problems.add(f"specimen.{key}", sp[key], "applies to preparation = \"friction\" or \"moist\" only")
            specimen[name] = sp[key]
    where = {k: f"scale.{scale}.{k}" if over.get(k) else k for k in schema.SCALE_TABLES}
    mat = {schema.MATERIAL_KEYS[k].field: v for k, v in merged["material"].items()}
    material = fidelity = model = None
    try:
        material = Material(**mat)
    except ValueError as exc:
        problems.add(where["material"], merged["material"], str(exc))
    fid = merged["fidelity"]
    preset = fid.get("preset", scale)
    kw = {schema.FIDELITY_KEYS[k].field: v for k, v in fid.items() if k != "preset"}
    try:
        fidelity = getattr(Fidelity, preset)(**kw)
    except ValueError as exc:
        problems.add(where["fidelity"], fid, str(exc))
    sm = merged["suction_model"]
    try:
        model = SuctionModel(sm.get("a", SuctionModel.a), sm.get("b_per_kPa", SuctionModel.b))
    except ValueError as exc:
        problems.add(where["suction_model"], sm, str(exc))
    return {"specimen": specimen, "material": material, "fidelity": fidelity, "suction_model": model,
            "track_void_ratio": bool(sm.get("track_void_ratio", False))}


def _tests(doc: dict, default_seed: int, head: dict, problems: Problems) -> list[TestSpec]:
    raw = doc.get("test")
    if raw is None:
        problems.missing("test", "a programme needs at least one [[test]]")
        return []
    if not isinstance(raw, list) or not raw:
        problems.add("test", raw, "must be an array of [[test]] tables")
        return []
    out, seen = [], {}
    for i, t in enumerate(raw):
        if not isinstance(t, dict):
            problems.add(f"test[{i}]", t, "must be a [[test]] table")
            continue
        for where, test, point in expand(t, f"test[{i}]", problems):
            spec = _test(test, where, point, default_seed, head, problems)
            if spec is None:
                continue
            k = test.get("replicates", head.get("replicates", 1))
            if spec.seed + k - 1 >= bounds.SEED.hi:
                problems.add(f"{where}.seed", spec.seed, f"with replicates = {k} the seeds reach {spec.seed + k - 1}; "
                             f"{bounds.SEED.range_text()}")
                continue
            for rep in _replicates(spec, k):
                if not bounds.TEST_ID_CHARS.accepts(len(rep.test_id)):
                    problems.add(f"{where}.id", rep.test_id, f"a test id is a file name of {len(rep.test_id)} "
                                 f"characters; its length {bounds.TEST_ID_CHARS.range_text()}")
                    break
                if rep.test_id in seen:
                    problems.add(f"{where}.id", rep.test_id, f"duplicate test id (also {seen[rep.test_id]})")
                seen[rep.test_id] = where
                out.append(rep)
    return out


def _replicates(spec: TestSpec, k: int) -> list[TestSpec]:
    """``k`` replicates of a test: ids ``ID_r0 .. ID_r{k-1}`` on specimen seeds ``seed .. seed + k - 1``
    (one test, id unchanged, when ``k = 1``). Replicate ``r`` of every test of a programme uses the
    same specimen, so comparisons between tests are paired within a replicate."""
    base = {"replicate_of": spec.test_id, "replicates": k}
    if k == 1:
        return [replace(spec, attrs={**spec.attrs, **base, "replicate": 0})]
    return [replace(spec, test_id=f"{spec.test_id}_r{r}", seed=spec.seed + r,
                    attrs={**spec.attrs, **base, "replicate": r}) for r in range(k)]


def _test(test: dict, where: str, point: dict, default_seed: int, head: dict,
          problems: Problems) -> TestSpec | None:
    n = len(problems)
    top = schema.check_table(test, schema.TEST_KEYS, where, problems, "a test", skip=schema.TEST_SPECIAL)
    tid = top.get("id")
    if tid is not None and not schema.ID_RE.match(tid):
        problems.add(f"{where}.id", tid, "a test id is a file name: letters, digits and _ . + - only, "
                     f"at most {bounds.TEST_ID_CHARS.hi} characters")
    raw_stages = test.get("stages")
    if raw_stages is None:
        problems.missing(f"{where}.stages", "a test needs a list of stages")
        return None
    if not isinstance(raw_stages, list) or not raw_stages:
        problems.add(f"{where}.stages", raw_stages, "must be a non-empty list of stage tables")
        return None
    stages = [schema.check_stage(s, f"{where}.stages[{k}]", problems) for k, s in enumerate(raw_stages)]
    if len(problems) > n:
        return None
    attrs = schema.check_sequence(stages, top, where, problems)
    if len(problems) > n:
        return None
    attrs["figures"] = top["figures"]
    if "description" in top:
        attrs["description"] = top["description"]
    # the test's stage control: the cell's default, which stage-level keys override
    attrs["stage_duration"] = top.get("stage_duration_s", head.get("stage_duration_s", EQUILIBRIUM))
    return TestSpec(test_id=tid, seed=top.get("seed", default_seed), stages=tuple(_cell_stages(stages)),
                    attrs=attrs, sweep=point, table=test)


def _cell_stages(stages: list[dict]) -> list[Stage]:
    """Programme stages -> cell stages, by the keys declared in ``dem_lab.stages`` (each key
    feeds its cell keyword; a compress list or ``via_kPa`` gives one stage per stress); a stage's
    own ``stage_duration_s`` becomes the ``duration`` of each cell stage it gives."""
    out, p_now = [], 0.0
    for st in stages:
        kind = cell_stages.STAGES[st["stage"]]
        first = len(out)
        if kind.name == "compress":
            targets = st["p_kPa"] if isinstance(st["p_kPa"], list) else [st["p_kPa"]]
            for p in targets:
                lo, hi = sorted((p_now, p))
                via = sorted((v for v in st.get("via_kPa", []) if lo < v < hi), reverse=p < p_now)
                out += [_cell_stage(kind, {**st, "p_kPa": v}) for v in via + [p]]
                p_now = p
        else:
            out.append(_cell_stage(kind, st))
            if kind.name == "load":
                p_now = 0.5 * (st["sigma1_kPa"] + st["sigma3_kPa"])
        if "stage_duration_s" in st:
            for stage in out[first:]:
                stage.kwargs["duration"] = st["stage_duration_s"]
    return out


def _cell_stage(kind, st: dict) -> Stage:
    """One cell stage of kind ``kind`` from the programme stage ``st`` (one stress for compress):
    its keyword arguments (the stage duration apart) and its label."""
    kw = {p.arg: st[p.key] for p in kind.params if p.key in st and p.arg and p.type != "duration"}
    values = {k: fmt(v) for k, v in st.items()}
    label = "".join(seg.format(**values) for seg in kind.label
                    if all(name in values for name in re.findall(r"{(\w+)}", seg)))
    return Stage(kind.name, kw, label)


def validate_file(path) -> dict[str, Programme]:
    """Check a programme file at every scale; returns ``{scale: Programme}``."""
    return {s: load_programme(path, s) for s in schema.SCALES}
