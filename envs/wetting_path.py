"""``dem_lab/WettingPath-v0``: choose a loading and wetting path for an unsaturated DEM specimen."""

from __future__ import annotations

import math
import sys

import gymnasium as gym

from ..cell.batch import drive_batch
from . import spaces
from .config import EnvConfig
from .episode import SpecimenEpisode
from .tasks import make_task


class WettingPathEnv(gym.Env):
    """
    ## Description

    A virtual suction-controlled biaxial test on a 2D DEM specimen of bonded discs (the seed
    paper: an adhesive force ``P_s`` at every contact stands in for capillary suction, seed
    sections 2-3). Each step the agent changes the net stresses and the
    suction by small increments; the cell (``dem_lab.cell.TriaxialCell``) then sets the suction
    (``set_suction``: suction -> ``sigma_0(s)`` -> ``P_s`` by inverting seed Eq. 4) and servos the
    walls to the new net stresses until equilibrium (``load``). Releasing suction at constant
    stress is wetting; if the bonded structure is open and the stress high enough, it collapses
    (seed section 3.2, Figs. 6-9). The env adds no physics: it maps actions to cell stages and
    reads the cell's records.

    ## Action Space

    `Box(-1, 1, (3,), float32)`. With `action_mode="sigma"` (default) the components are
    `(d sigma1, d sigma3, d s)` = action x `(max_dsigma, max_dsigma, max_dsuction)`, default
    25 kPa, 25 kPa and 30 kPa per step. With `action_mode="pq"` they are `(d p, d q, d s)`,
    `p = (sigma1 + sigma3) / 2`, `q = sigma1 - sigma3`. Increments add to the net stresses the cell
    holds and to the current suction; commanded stresses stay in `[stress_min, stress_max]`
    (default 5-400 kPa, `info["stress_limited"]` when limited), suction in `[0, suction_max]`
    (default 300 kPa), and a suction below `suction_zero_tol` (1 kPa) is full wetting, `s = 0`.
    Actions outside the space are clipped, never wrapped, and flagged `info["action_clipped"]`;
    NaN components count as 0.

    ## Observation Space

    `Box(low, high, (15 + B,), float32)`, `B = 18` contact-orientation bins by default (33 values);
    names in `env.unwrapped.observation_names`. Values outside the bounds are clipped; a non-finite
    value is replaced by 0 and reported (`info["nan_replaced"]`, `info["nan_fields"]`).

    | Index        | Observation                                          | Units | Min  | Max  |
    |--------------|------------------------------------------------------|-------|------|------|
    | 0, 1         | axial, lateral strain `eps1`, `eps3` (compression +) | 1     | -0.5 | 0.5  |
    | 2            | volumetric strain `eps_v = eps1 + eps3`              | 1     | -1   | 1    |
    | 3            | void ratio `e` (2D)                                  | 1     | 0    | 2    |
    | 4, 5         | measured net stresses `sigma1`, `sigma3` (walls)     | kPa   | 0    | 5000 |
    | 6, 7         | commanded net stresses (what the actions move)       | kPa   | 0    | 5000 |
    | 8            | suction `s`                                          | kPa   | 0    | 1e4  |
    | 9            | adhesive force per contact `P_s` (seed Eq. 5)        | N     | 0    | 500  |
    | 10 .. 9+B    | contact normals per orientation bin / all contacts, `M(theta)` over [0, 180) deg | 1 | 0 | 1 |
    | 10+B         | fabric anisotropy `2 (l1 - l2) / (l1 + l2)`          | 1     | 0    | 2    |
    | 11+B         | coordination number (particle contacts per disc)     | 1     | 0    | 12   |
    | 12+B, 13+B   | goal `sigma1`, `sigma3`                              | kPa   | 0    | 5000 |
    | 14+B         | goal void ratio (0 if the task has none)             | 1     | 0    | 2    |

    ## Rewards

    `r = Phi(after) - Phi(before) - task_cost - 0.01 + 1 [goal reached] - P [failure or cell error]`
    with `P = 1` (`avoid_failure`: 5)
    (potential-based shaping; `dem_lab.envs.tasks` has the details). Stress terms use the commanded
    stresses, `d_stress = (|sigma1 - g1| / g1 + |sigma3 - g3| / g3) / 2`.

    * `task="min_collapse"` (default): end at the goal net stress (default `sigma1 = 150`,
      `sigma3 = 100` kPa) fully wetted with the least collapse. `Phi = -(d_stress + s / s_ref)`,
      `s_ref = max(initial_suction, max_dsuction)`; `task_cost` = 100 x the contractive volumetric
      strain of each step that lowers the suction (percent). The episode total of that strain is
      `info["collapse_strain"]`.
    * `task="target_void_ratio"`: reach `goal_e` (default 0.235; walls 0.258; within `e_tol`) at the goal net
      stress (default 150, 100 kPa), e.g. by partial wetting. `Phi = -(d_stress + |e - goal_e| / 0.01)`,
      no task cost.
    * `task="avoid_failure"`: end fully wetted at a high stress ratio (default 270, 100 kPa) without
      failing (wetting at a high stress ratio can fail the soil, seed Fig. 9); `Phi` as
      `min_collapse`, no task cost, failure or cell error costs 5.

    ## Starting State

    A specimen of `n` discs (default 100, the seed's grading, `Specimen.paper(n, seed, boundary)`
    from the on-disk library) in a periodic cell (`boundary="periodic"`, default; or `"walls"`)
    with the seed drawn by the env's RNG from `specimen_seeds` (default 0-7; any seeds >= 0 work).
    Every default specimen collapses on wetting at the default goal stress (1.0-3.5 % volumetric
    strain on the scripted paths; docs/envs.md, where the size is chosen from the
    representativeness table of docs/physics.md). Suction `initial_suction` (147 kPa, about
    `P_s` = 5 N) is applied to the as-generated assembly, which is then compressed to
    `initial_sigma1`, `initial_sigma3`
    (20, 20 kPa). Reset `options` override: `sigma1`, `sigma3` or `p` (kPa), `suction` (kPa),
    `n` (discs), `specimen_seed`.

    ## Episode End

    1. Termination: the task's goal is reached (`info["is_success"]`).
    2. Termination: failure (`info["failure"]`): measured principal stress ratio at or beyond
       `failure_ratio` (3) either way, or `|eps1|` or `|eps3|` beyond `strain_limit` (0.15). A
       command at or beyond `failure_ratio` is refused by an interlock and ends the episode the
       same way without running the DEM (`"stress ratio (commanded)"`).
    3. Termination: the cell could not hold the commanded state within `max_dem_steps`, or the DEM
       failed numerically (`StageError`, `SimulationError`): `info["error"]` holds the message; no
       exception reaches the caller.
    4. Truncation: `max_episode_steps` env steps (40 as registered; `gym.make` applies it with
       `TimeLimit`, `gym.make_vec` passes it to the vector env; change it with
       `gym.make(..., max_episode_steps=N)`).

    After termination, or after the `TimeLimit` wrapper of `gym.make` truncated the episode,
    `step()` warns and returns the last observation without running the DEM until `reset()`.

    ## Arguments

    ```python
    >>> import gymnasium as gym, dem_lab
    >>> env = gym.make("dem_lab/WettingPath-v0", task="target_void_ratio", goal_e=0.25, n=150)
    >>> obs, info = env.reset(seed=0, options={"p": 50.0, "suction": 100.0})
    ```

    | Parameter | Default | Description |
    |---|---|---|
    | `task` | `"min_collapse"` | `"min_collapse"`, `"target_void_ratio"` or `"avoid_failure"` |
    | `action_mode` | `"sigma"` | `"sigma"` (d sigma1, d sigma3, d s) or `"pq"` (d p, d q, d s) |
    | `boundary` | `"periodic"` | `"periodic"` (a periodic cell) or `"walls"` |
    | `n` | 100 | discs per specimen |
    | `specimen_seeds` | (0, ..., 7) | library seeds drawn from at reset |
    | `initial_sigma1`, `initial_sigma3` | 20, 20 | kPa, starting net stresses |
    | `initial_suction` | 147 | kPa, starting suction |
    | `max_dsigma`, `max_dsuction` | 25, 30 | kPa, largest increments per step |
    | `stress_min`, `stress_max` | 5, 400 | kPa, range of commanded net stresses |
    | `suction_max`, `suction_zero_tol` | 300, 1 | kPa |
    | `failure_ratio`, `strain_limit` | 3.0, 0.15 | failure criteria |
    | `stress_tol`, `unbalanced_tol` | 0.05, 0.02 | equilibrium tolerances (None: the `fidelity`'s) |
    | `max_dem_steps` | 150000 | DEM step cap per env step (the longest scripted step: docs/envs.md) |
    | `reset_max_dem_steps` | 300000 | DEM step cap of the stages that build the initial state |
    | `max_episode_steps` | 40 | `gym.make` / `gym.make_vec` argument: env steps before truncation |
    | `fidelity` | `dem_lab.envs.config.FAST` | base `Fidelity` (time step, servo, bins, ...) |
    | `goal_sigma1`, `goal_sigma3`, `goal_e` | 150, 100, 0.235 (walls 0.258) | goal stresses (kPa); void ratio |
    | `goal_tol`, `e_tol` | 0.05, 0.002 | relative stress and absolute void ratio tolerances |
    | `render_mode`, `render_px` | None, (240, 400) | `"rgb_array"` and its frame size (pixels) |

    Bad keywords (a misspelt one names the nearest keyword), unknown tasks, impossible goals, bad
    reset options and boolean, complex or string actions raise `ValueError` naming the value.

    ## Vectorized environment

    `gym.make_vec("dem_lab/WettingPath-v0", num_envs=8)` builds `WettingPathVectorEnv`, which steps
    all specimens together through `dem_lab.cell.batch.drive_batch` with NEXT_STEP autoreset.

    ## Version History

    * v0: Initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, render_mode: str | None = None, **kwargs):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r}: must be None or one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.config = EnvConfig.from_keywords(kwargs)
        self.task = make_task(self.config)
        self._episode = SpecimenEpisode(self.config, self.task)
        self.observation_space = self._episode.observation_space
        self.action_space = spaces.action_space()
        self.observation_names = tuple(f[0] for f in spaces.observation_fields(self._episode.n_bins))
        self._time_limit = None

    @property
    def cell(self):
        """The :class:`~dem_lab.cell.TriaxialCell` of the current episode (its ``results`` are the test)."""
        return self._episode.cell

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._time_limit = _time_limit_wrapping(self)
        return self._episode.reset(self.np_random, options)

    def step(self, action):
        ep = self._episode
        ep.check_started()
        if not ep.done and _truncated(self._time_limit):
            ep.done = True   # TimeLimit truncated the last step: the episode has ended, as after termination
            ep.last = (*ep.last[:3], True)
        if ep.done:
            gym.logger.warn("step() called after the episode ended (terminated or truncated); call reset(). "
                            "Returning the last observation.")
            obs, reward, terminated, truncated = ep.last
            return obs.copy(), reward, terminated, truncated, {"error": "episode has ended"}
        outcome = drive_batch([ep.cell], [ep.begin(action)])[0]
        return ep.end(outcome)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn('render() without render_mode; use gym.make(..., render_mode="rgb_array")')
            return None
        if self._episode.cell is None:
            raise RuntimeError("call reset() before render()")
        return self._episode.render()



def _time_limit_wrapping(env):
    """The ``TimeLimit`` wrapper whose ``reset`` is calling ``env.reset`` (``gym.make`` puts one outside
    the env), found on the call stack; None when the env is used without one. (A plain reference: the
    cycle env <-> wrapper pickles and is collected like any other.)

    A truncation is the wrapper's decision, taken after the env's ``step`` returns, and Gymnasium
    gives the env no link to its wrappers; the env reads the wrapper's step count to know that the
    episode it is asked to continue has ended.
    """
    frame = sys._getframe(1)
    for _ in range(16):
        frame = frame.f_back
        if frame is None:
            return None
        owner = frame.f_locals.get("self")
        if isinstance(owner, gym.wrappers.TimeLimit) and owner.unwrapped is env:
            return owner
    return None


def _truncated(limit) -> bool:
    """The ``TimeLimit`` wrapper ``limit`` has used its step budget (its last step returned truncated)."""
    steps = getattr(limit, "_elapsed_steps", None)
    return steps is not None and steps >= getattr(limit, "_max_episode_steps", math.inf)
