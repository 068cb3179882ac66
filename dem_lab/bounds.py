"""The type and range of every input, in one place (docs/limits.md).

The lab API (``TriaxialCell``, ``Fidelity``, ``Material``, ``SuctionModel``), the specimen generator and
the programme checker (``dem_lab.paths.schema``) check their inputs against the same :class:`Bound`
objects, so a value refused in a programme file is refused by the API with the same range, and the
other way round. ``Fidelity.BOUNDS`` and ``Material.BOUNDS`` map each of their fields to its bound here;
their constructors check them and the programme checker builds its ``[fidelity]`` and ``[material]``
keys from them.

Types: a number is an ``int`` or ``float`` (or a NumPy scalar of either kind), never a boolean
(``True`` is not 1 kPa); an integer is an ``int`` (or NumPy integer), never a float such as ``2.0``
nor a boolean (NumPy booleans included). Every value must be finite. Upper limits are physical
(stresses, suction, ``P_s``) or practical (step counts, durations, disc counts from a memory
budget); material constants have none. Each limit's reason is in ``why`` and in docs/limits.md.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass


class InputError(ValueError):
    """A user input that dem-lab refuses; the message names the input, its value and what is allowed.

    The command line prints the message and exits with status 2 (docs/limits.md).
    """


def os_error_text(exc: OSError) -> str:
    """One line for a file-system error, as the command line prints it with status 2: the path(s) and the
    reason, without the errno number."""
    where = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f is not None)
    return f"{where}: {exc.strerror or exc}" if where else str(exc)


class BoundsError(InputError):
    """A value of the wrong type or outside its range."""


def _num(x: float) -> str:
    if x == math.inf:
        return "inf"
    if x == 2**63:
        return "2**63"
    if isinstance(x, int) or float(x).is_integer() and abs(x) < 1e6:
        return str(int(x))
    return f"{x:g}"


def _as_float(value) -> float:
    """``float(value)``; an integer too large for a float is infinite."""
    try:
        return float(value)
    except OverflowError:
        return math.inf


def is_number(value) -> bool:
    """A real number that is not a boolean (``int``, ``float``, NumPy scalars of those kinds)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_bool(value) -> bool:
    return isinstance(value, bool) or getattr(getattr(value, "dtype", None), "kind", "") == "b"


def is_integer(value) -> bool:
    """An integer that is not a boolean (``int``, NumPy integers)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


@dataclass(frozen=True)
class Bound:
    """A typed range: a number (or an integer) from ``lo`` to ``hi``, each end open or closed, in ``unit``."""

    lo: float
    hi: float
    unit: str = ""
    integer: bool = False
    lo_open: bool = False
    hi_open: bool = False
    why: str = ""           # where the limits come from (docs/limits.md)

    def interval(self) -> str:
        """``(0, 100000] kPa``."""
        u = f" {self.unit}" if self.unit else ""
        close = ")" if self.hi_open or self.hi == math.inf else "]"
        return f"{'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}{close}{u}"

    def range_text(self) -> str:
        return f"must be {'an integer' if self.integer else 'a number'} in {self.interval()}"

    def accepts(self, value) -> bool:
        if not (is_integer(value) if self.integer else is_number(value)):
            return False
        v = value if self.integer else _as_float(value)
        if not self.integer and not math.isfinite(v):
            return False
        lo_ok = v > self.lo if self.lo_open else v >= self.lo
        hi_ok = v < self.hi if self.hi_open else v <= self.hi
        return lo_ok and hi_ok

    def reason(self, value) -> str:
        """Why ``value`` is refused (for a value :meth:`accepts` refuses)."""
        if _is_bool(value):
            return f"a boolean is not a number; {self.range_text()}"
        if self.integer and is_number(value) and not is_integer(value):
            return f"{self.range_text()} (not a float)"
        if is_number(value) and not is_integer(value) and not math.isfinite(value):
            return f"{self.range_text()} (not {value!r})"
        return self.range_text()

    def refusal(self, value) -> str | None:
        """None if ``value`` is accepted, else why not."""
        return None if self.accepts(value) else self.reason(value)

    def check(self, name: str, value):
        """``value`` as ``int`` or ``float``; raises :class:`BoundsError` naming ``name``, the value and the range."""
        if not self.accepts(value):
            u = f" {self.unit}" if self.unit and is_number(value) else ""
            raise BoundsError(f"{name} = {value!r}{u}: {self.reason(value)}")
        return int(value) if self.integer else float(value)


# ----------------------------------------------------------------------------- stresses and bonds
STRESS_KPA = Bound(0.0, 1e5, "kPa", lo_open=True, why=(
    "100 MPa: soil grains crush well below it (sands from about 10 MPa), and with Table I stiffness "
    "(kn = 9e9 N/m/m) the mean contact overlap reaches about 1 % of a disc diameter"))
#: A stress in Pa (``dem-lab bench kernel --stress``): STRESS_KPA in SI units.
STRESS_PA = Bound(0.0, STRESS_KPA.hi * 1e3, "Pa", lo_open=True, why=STRESS_KPA.why)
SUCTION_KPA = Bound(0.0, 1e6, "kPa", why=(
    "1 GPa: the suction of oven-dry soil, where every soil-water characteristic curve ends"))
P_S_N = Bound(0.0, 1e4, "N", why=(
    "10 kN: at the paper's R_m = 3.5 mm and e = 0.262, Eq. 4 gives a bonding stress of 1.3e5 kPa, "
    "above the stress bound (the paper's largest P_s is 20 N)"))
STRESS_RATIO = Bound(1.0, 100.0, why=(
    "sigma1 / sigma3 on a compression path; a granular specimen fails near 3-5, so 100 is never reached "
    "by a stable state"))
AXIAL_STRAIN = Bound(0.0, 0.5, lo_open=True, hi_open=True, why="one shear stage; 0.5 halves the specimen")
STRAIN_RATE_PER_S = Bound(0.0, 1e3, "1/s", lo_open=True, why=(
    "1000 /s shears 10 % in 0.1 ms, far from quasi-static at any stress of the bounds"))
RELEASE_RATE_N_PER_S = Bound(0.0, 1e12, "N/s", lo_open=True, why=(
    "releases the largest P_s (1e4 N) in 1e-8 s, less than one DEM step: any faster rate is the same release"))
RELEASE_RATE_KPA_PER_S = Bound(0.0, 1e14, "kPa/s", lo_open=True, why=(
    "releases the largest suction (1e6 kPa) in 1e-8 s, less than one DEM step"))
WET_INCREMENTS = Bound(1, 1000, integer=True, why="each increment is a stage of its own")

# ----------------------------------------------------------------------------- lab CSV (docs/lab_csv.md)
LAB_STRESS_KPA = Bound(0.0, STRESS_KPA.hi, "kPa", why=(
    "a mean net stress of a soil test: not negative (no tension), and below where grains crush (STRESS_KPA)"))
LAB_DEVIATOR_KPA = Bound(-STRESS_KPA.hi, STRESS_KPA.hi, "kPa", why="a deviator stress, negative in extension")
LAB_VOID_RATIO = Bound(0.0, 10.0, lo_open=True, why=(
    "the void ratio of a soil: positive; 10 is above the loosest natural soils (peats, about 8)"))
LAB_STRAIN = Bound(-1.0, 1.0, why="a strain as a fraction: 1 (100 %) closes every void and more")

# ----------------------------------------------------------------------------- counts and times
SEED = Bound(0, 2**63, integer=True, hi_open=True, why=(
    "numpy.random.default_rng takes any non-negative integer; result files store the seed as int64"))
STEPS = Bound(1, 10**9, integer=True, why=(
    "1e9 DEM steps are about 4 h for 600 discs at 40 M particle-steps/s (docs/benchmarks.md)"))
ANGLE_BINS = Bound(2, 360, integer=True, why="orientation bins over [0, 180) deg: 0.5 deg at most")
DURATION_S = Bound(0.0, 60.0, "s", lo_open=True, why=(
    "60 s of physical time are 3e8 steps at the paper's dt = 2e-7 s; the cell also refuses a duration "
    "that needs more than Fidelity.max_stage_steps steps"))
REPLICATES = Bound(1, 1000, integer=True, why="result files per test")
REPEATS = Bound(1, 1000, integer=True, why="timed repeats of a benchmark (the median is reported)")
LOAD_PROCESSES = Bound(0, 64, integer=True, why="CPU-bound processes a benchmark starts beside itself")
NUM_ENVS = Bound(1, 256, integer=True, why="specimens of one vector env: 256 x 100 discs is a 25 600-disc batch")
#: A test id names its result file ``<id>.nc``, its checkpoint and the temporary ``<id>.nc.<pid>.tmp`` of an
#: atomic write; ids are ASCII (letters, digits, ``_ . + -``), so characters are bytes.
TEST_ID_CHARS = Bound(1, 200, "characters", integer=True, why=(
    "file systems limit a file name to 255 bytes; 200 leaves room for the .nc suffix and the .<pid>.tmp "
    "of the atomic write (replicates and sweeps lengthen an id: the limit is on the final id)"))
E0 = Bound(0.15, 2.0, lo_open=True, hi_open=True, why="the void ratios the specimen generator supports")

# ----------------------------------------------------------------------------- numerics (Fidelity)
DT_S = Bound(0.0, 1e-3, "s", lo_open=True, why="the cell also refuses any dt above its stability limit")
DT_FRACTION = Bound(0.0, 1.0, lo_open=True, why="of the single-contact critical step")
LOCAL_DAMPING = Bound(0.0, 1.0, hi_open=True, why="Cundall's alpha: 1 would remove every unbalanced force")
MASS_SCALE = Bound(0.0, 1e4, lo_open=True, why="density scaling; x 1e4 already makes the critical step 100 x longer")
INERTIAL_NUMBER = Bound(0.0, 1.0, lo_open=True, why="I = 1 is a rapid granular flow, not a quasi-static test")
STRESS_TOL = Bound(0.0, 1.0, lo_open=True, hi_open=True, why="relative stress error (1 = 100 %)")
UNBALANCED_TOL = Bound(0.0, 10.0, lo_open=True, why="mean net force / mean contact force")
SERVO_GAIN = Bound(0.0, 4.0, lo_open=True, why="proportional gain of the wall servo (dem_lab.cell.servo)")
SERVO_INTEGRAL_GAIN = Bound(0.0, 1.0, why="per servo update")

# ----------------------------------------------------------------------------- material (Table I overrides)
NORMAL_STIFFNESS = Bound(0.0, math.inf, "N/m/m", lo_open=True, why=(
    "no physical upper limit; 0 would let discs pass through each other"))
SHEAR_STIFFNESS = Bound(0.0, math.inf, "N/m/m")
DAMPING = Bound(0.0, math.inf, "N s/m/m")
FRICTION_DEG = Bound(0.0, 90.0, "deg", hi_open=True, why="tan(90 deg) is infinite")
DENSITY = Bound(0.0, math.inf, "kg/m^3", lo_open=True)
THICKNESS_M = Bound(0.0, math.inf, "m", lo_open=True)
CAPILLARY_RANGE_M = Bound(0.0, 1.25e-3, "m", why=(
    "half the paper's smallest disc radius (2.5 mm): a pendular bridge ruptures at a gap of order the cube "
    "root of its liquid volume (Lian, Thornton & Adams 1993), a small fraction of the radius; a "
    "Simulation also refuses a range above half its own smallest radius"))
SUCTION_A = Bound(0.0, math.inf, lo_open=True, why="sigma_0 = s / (a + b s): initial slope 1/a")
SUCTION_B_PER_KPA = Bound(0.0, math.inf, "1/kPa", why="asymptote 1/b kPa; 0: no asymptote")

# ----------------------------------------------------------------------------- the Gymnasium env (EnvConfig)
ENV_STRESS_KPA = Bound(0.0, 1e4, "kPa", lo_open=True, why=(
    "10 MPa: the env commands net stresses in [stress_min, stress_max]; a 100-disc specimen fails or "
    "crushes its contacts long before (STRESS_KPA is the cell's own limit)"))
ENV_SUCTION_KPA = Bound(0.0, 1e4, "kPa", lo_open=True, why=(
    "10 MPa: above any suction at which the pendular bridges of the seed's model exist"))
FAILURE_RATIO = Bound(1.0, 100.0, lo_open=True, why=(
    "the principal stress ratio of the failure interlock; 1 would fail at once, and as STRESS_RATIO "
    "a granular specimen fails near 3-5"))
ENV_STRAIN_LIMIT = Bound(0.0, 0.5, lo_open=True, why="|eps1| or |eps3| that stops the test; 0.5 halves the specimen")
GOAL_TOL = Bound(0.0, 1.0, lo_open=True, why="relative stress error of 'at the goal stress' (1 = 100 %)")
E_TOL = Bound(0.0, 1.0, lo_open=True, why="void ratio tolerance of target_void_ratio; 1 is beyond any collapse")
RENDER_PX = Bound(16, 4096, "px", integer=True, why="width or height of an rgb_array frame")
ENV_SURCHARGE = Bound(1.0, 10.0, why=(
    "factor of the surcharge_first baseline on the goal stresses; 10 x the default goal is beyond stress_max"))

EQUILIBRIUM = "equilibrium"   # a stage duration meaning "end the stage at equilibrium"


def check_duration(name: str, value):
    """A stage duration: ``None`` or ``"equilibrium"`` (end at equilibrium, returned as given), else
    seconds of physical time in :data:`DURATION_S`."""
    if value is None or value == EQUILIBRIUM:
        return value
    why = DURATION_S.refusal(value)
    if why:
        raise BoundsError(f"{name} = {value!r}: a stage duration {why} of physical time, or {EQUILIBRIUM!r}")
    return float(value)


# ----------------------------------------------------------------------------- disc counts
#: Memory budget of one test (one cell, its records and its result file), bytes.
MEMORY_BUDGET = 4 * 2**30
#: Memory of a test: a fixed part (interpreter, NumPy, Numba, xarray) plus a part per disc
#: (state, contact table, records and snapshots of a 20-stage test), measured (docs/limits.md).
MEMORY_FIXED = 200 * 2**20
MEMORY_PER_DISC = 4000
#: Smallest specimen the generator makes: at the paper's e0 = 0.262, 80, 90 and 100 discs relaxed for every
#: seed tried (0-39); at 60-70 discs 2 or 3 of 6 seeds jam, at 5-40 all do, at 2-4 the box is narrower than
#: a large disc (docs/limits.md).
DISCS_MIN = 80
DISCS_MAX = (MEMORY_BUDGET - MEMORY_FIXED) // MEMORY_PER_DISC


#: Smallest periodic specimen (``Specimen.generate(boundary="periodic")``, a square cell at e0 = 0.262 of the
#: paper's grading): a periodic cell must stay ``core.periodic.MIN_CELLS`` = 3 pair reaches wide, a reach being
#: ``2 r_max + skin`` = 9.5 mm at the default skin 0.2 r_min. 24 discs make a cell just 3 reaches wide as
#: generated, which the first compression makes too narrow; 38 discs keep 3 reaches after the cell's sides
#: shrink by 20 % (a compression to a dense packing and the axial strain of a shear), docs/limits.md.
PERIODIC_DISCS_MIN = 38
#: the env's specimens: from the smallest that generates up to the paper specimen's 5443 discs
ENV_DISCS = Bound(DISCS_MIN, 5443, "discs", integer=True, why=(
    "smallest: as DISCS; largest: the paper specimen, already 50 x the env's default cost per step"))
ENV_PERIODIC_DISCS = Bound(PERIODIC_DISCS_MIN, 5443, "discs", integer=True, why=(
    "smallest: as PERIODIC_DISCS; largest: the paper specimen, already 50 x the env's default cost per step"))


def memory_estimate(n: int) -> int:
    """Estimated peak memory (bytes) of one test on ``n`` discs."""
    return MEMORY_FIXED + MEMORY_PER_DISC * int(n)


def _gb(nbytes: float) -> str:
    return f"{nbytes / 2**30:.3g} GiB"


DISCS = Bound(DISCS_MIN, DISCS_MAX, "discs", integer=True, why=(
    f"smallest: the smallest specimen that generates for every seed tried; largest: {_gb(MEMORY_BUDGET)} of "
    f"memory per test ({MEMORY_FIXED // 2**20} MiB + {MEMORY_PER_DISC} bytes per disc)"))


PERIODIC_DISCS = Bound(PERIODIC_DISCS_MIN, DISCS_MAX, "discs", integer=True, why=(
    "smallest: a periodic cell 3 pair reaches wide after its sides shrink by 20 %; largest: "
    f"{_gb(MEMORY_BUDGET)} of memory per test ({MEMORY_FIXED // 2**20} MiB + {MEMORY_PER_DISC} bytes per disc)"))


def refusal(bound: Bound, value) -> str | None:
    """None if ``bound`` accepts ``value``, else why not; a disc count above :data:`DISCS` with its
    estimated memory."""
    if bound in (DISCS, PERIODIC_DISCS) and is_integer(value) and value > bound.hi:
        return (f"needs about {_gb(memory_estimate(value))} of memory per test, more than the budget of "
                f"{_gb(MEMORY_BUDGET)}; {bound.range_text()}")
    return bound.refusal(value)


def check_discs(name: str, value) -> int:
    """A disc count in :data:`DISCS`; a count above it is refused with its estimated memory."""
    why = refusal(DISCS, value)
    if why:
        raise BoundsError(f"{name} = {value!r}{' discs' if is_number(value) else ''}: {why}")
    return int(value)


def check_periodic_discs(name: str, value) -> int:
    """A disc count in :data:`PERIODIC_DISCS` (a periodic specimen); else :class:`BoundsError` naming the
    count and the smallest a periodic cell holds."""
    why = refusal(PERIODIC_DISCS, value)
    if why:
        raise BoundsError(f"{name} = {value!r}{' discs' if is_number(value) else ''} in a periodic cell: {why} "
                          f"(the smallest periodic specimen is {PERIODIC_DISCS_MIN} discs)")
    return int(value)
