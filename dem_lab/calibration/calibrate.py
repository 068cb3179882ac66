"""Bayesian calibration of model parameters to replayed lab tests (docs/calibration.md).

The scheme is an iterative Bayesian filter in the spirit of GrainLearning (Cheng et al. 2019,
"An iterative Bayesian filtering framework for fast and automated calibration of DEM models",
CMAME 350), on a surrogate:

1. iteration 0 runs the DEM at a scrambled Sobol design over the uniform prior box
   (``scipy.stats.qmc.Sobol``);
2. after every iteration a quadratic response surface of each compared quantity (the replicate
   mean) is fitted in the parameters by least squares, over every point run so far;
3. the likelihood of the lab vector ``y`` is a multivariate Student t with ``T_DOF`` degrees of
   freedom, ``y ~ t_nu(mu(theta), C)``, ``C = S_rep + diag(s2_fit + floor^2)``
   (docs/calibration.md, "The noise model"). ``S_rep`` is the DEM's own specimen-to-specimen
   covariance of ONE specimen (pooled over the points from the replicates' Helmert contrasts, shrunk
   towards its diagonal by Ledoit & Wolf 2004, J. Multivariate Anal. 88, since the replicates are
   few): the lab specimen is one draw of that scatter, which is not model error. Every point runs
   on specimens of its own (``point_seed``), so the scatter of the replicate means is independent
   from point to point and shows in ``s2_fit``, the residual variance of the surface (its own
   error); ``floor`` is a resolution floor (``FLOOR``). The t (a Gaussian whose scale is itself
   uncertain) keeps one intermittent collapse, far in the Gaussian's tail, from pinning the parameters;
4. the posterior over the prior box is sampled on the surface with emcee's affine-invariant
   ensemble sampler (Foreman-Mackey et al. 2013, PASP 125), and the next iteration's points are
   drawn from it.

Every DEM run of a point is a programme test (``replay.programme_text``) on the point's own specimen
seeds, run with ``dem_lab.paths.run_test``; the runs of one iteration go to a process pool (or Dask) together.
Everything is seeded, and a run continues bit-identically from its checkpoint, so a killed
calibration restarted on the same directory reaches the same posterior.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import hashlib
import json
import multiprocessing as mp
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dem_lab.bounds import InputError

from ..atomic import replacing
from .replay import DEFAULTS, QUANTITIES, ReplayTest, lab_observations, plan, programme_text, replicate_observations

#: parameter name -> (programme table, key, unit, default prior range)
PARAMS = {
    "b": ("suction_model", "b_per_kPa", "1/kPa", (0.001, 0.05)),
    "a": ("suction_model", "a", "1", (0.2, 5.0)),
    "friction": ("material", "phi_pp_deg", "deg", (5.0, 35.0)),
    "e0": ("specimen", "e0", "1", (0.20, 0.30)),
}
#: resolution floor of each quantity in the likelihood (strains in 1, stress ratio in 1)
FLOOR = {"depsv": 1e-4, "deps1": 1e-4, "ratio": 0.01}
SETTINGS = "calibration.json"
WALKERS_PER_PARAM, MCMC_STEPS, MCMC_BURN = 8, 1500, 500
#: degrees of freedom of the Student t likelihood (the robust default of Lange, Little & Taylor 1989,
#: JASA 84, "Robust statistical modeling using the t distribution")
T_DOF = 4.0


class CalibrationError(InputError):
    """Bad calibration input (parameter, prior, budget) or a directory holding another calibration."""


class TooFewPoints(RuntimeError):
    """Too few parameter points had every DEM run done to fit the response surface."""


@dataclass(frozen=True)
class Prior:
    name: str
    lo: float
    hi: float

    @property
    def unit(self) -> str:
        return PARAMS[self.name][2]



def _write_json(path: Path, obj) -> None:
    """Write a checkpoint file whole or not at all (``dem_lab.atomic``): a calibration killed while
    writing resumes from the previous file, never from half of one."""
    with replacing(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1), encoding="utf-8")

def parse_priors(params: str, priors: list[str] | None = None) -> list[Prior]:
    """``"b,friction"`` and optional ``["b=0.002:0.03"]`` -> uniform priors (default ranges in ``PARAMS``)."""
    names = [p.strip() for p in params.split(",") if p.strip()]
    if not names or len(set(names)) != len(names):
        raise CalibrationError(f"--params {params!r}: give distinct names from {', '.join(PARAMS)}")
    ranges = {n: PARAMS[n][3] for n in names if n in PARAMS}
    for n in names:
        if n not in PARAMS:
            raise CalibrationError(f"--params: unknown parameter {n!r}; use some of {', '.join(PARAMS)}")
    for text in priors or []:
        name, _, rng = text.partition("=")
        lo, _, hi = rng.partition(":")
        try:
            lo_f, hi_f = float(lo), float(hi)
        except ValueError:
            raise CalibrationError(f"--prior {text!r}: write NAME=LO:HI, e.g. b=0.002:0.03") from None
        if name not in ranges:
            raise CalibrationError(f"--prior {text!r}: {name!r} is not one of --params {params!r}")
        if not (np.isfinite(lo_f) and np.isfinite(hi_f) and lo_f < hi_f):
            raise CalibrationError(f"--prior {text!r}: need finite LO < HI")
        ranges[name] = (lo_f, hi_f)
    return [Prior(n, *ranges[n]) for n in names]


def overrides(priors: list[Prior], theta) -> dict:
    """``programme_text`` keyword tables (material, suction_model, specimen) for parameter values ``theta``."""
    out: dict[str, dict] = {}
    for p, v in zip(priors, theta, strict=True):
        table, key = PARAMS[p.name][:2]
        out.setdefault(table, {})[key] = float(f"{float(v):.8g}")
    return out


# ============================================================================ surrogate and posterior
def design(u: np.ndarray, quadratic: bool) -> np.ndarray:
    """Regression matrix of points ``u`` (n, d) in [0, 1]^d: 1, u_i, and u_i u_j (i <= j) if quadratic."""
    cols = [np.ones(len(u))] + [u[:, i] for i in range(u.shape[1])]
    if quadratic:
        cols += [u[:, i] * u[:, j] for i in range(u.shape[1]) for j in range(i, u.shape[1])]
    return np.column_stack(cols)


@dataclass
class Surrogate:
    """Least-squares response surface of every quantity's replicate mean, with its noise model."""

    coef: np.ndarray        # (terms, M)
    quadratic: bool
    cov: np.ndarray         # (M, M) C = S_rep + diag(s2_fit + floor^2)
    s2_rep: np.ndarray      # (M,) one specimen's variance, the diagonal of S_rep
    s2_fit: np.ndarray
    nu: float = T_DOF       # Student t degrees of freedom; np.inf: Gaussian

    @property
    def var(self) -> np.ndarray:
        """Per-value noise variance, the diagonal of ``cov``."""
        return np.diag(self.cov).copy()

    def predict(self, u: np.ndarray) -> np.ndarray:
        return design(np.atleast_2d(u), self.quadratic) @ self.coef


def replicate_contrasts(ys: np.ndarray) -> np.ndarray:
    """``(n * (R - 1), M)`` independent zero-mean draws of one specimen's deviation from ``ys`` (n, R, M):
    per point the Helmert contrasts of its ``R`` replicates (orthonormal and orthogonal to their mean)."""
    from scipy.linalg import helmert

    h = helmert(ys.shape[1])            # (R - 1, R)
    return np.einsum("qr,nrm->nqm", h, ys).reshape(-1, ys.shape[2])


def shrunk_covariance(x: np.ndarray) -> np.ndarray:
    """Covariance of zero-mean draws ``x`` (k, M), shrunk towards its diagonal: Ledoit & Wolf (2004,
    J. Multivariate Anal. 88, eq. 14 with the estimators of its section 3.3) applied to the
    standardised draws, whose target ``mu I`` is then the identity, i.e. the diagonal of the
    covariance is kept and the correlations are shrunk towards zero."""
    k, m = x.shape
    sd = np.sqrt((x ** 2).mean(axis=0))
    z = x / np.where(sd > 0, sd, 1.0)
    s = z.T @ z / k
    mu = np.trace(s) / m
    d2 = ((s - mu * np.eye(m)) ** 2).sum() / m
    outer = np.einsum("ki,kj->kij", z, z)
    b2 = min(((outer - s) ** 2).sum() / m / k ** 2, d2)
    shrink = b2 / d2 if d2 > 0 else 1.0
    r = shrink * mu * np.eye(m) + (1.0 - shrink) * s
    return sd[:, None] * r * sd[None, :]


def fit_surrogate(u: np.ndarray, ys: np.ndarray, floor: np.ndarray, nu: float = T_DOF) -> Surrogate:
    """``u`` (n, d) points in [0, 1]^d, ``ys`` (n, R, M) replicate values (module docstring, step 2-3),
    each point's replicates on specimens of its own: the lab specimen's scatter ``S_rep`` plus the
    surface's residual variance, which holds the scatter of the points' replicate means."""
    n, d = u.shape
    mean = ys.mean(axis=1)
    s_rep = shrunk_covariance(replicate_contrasts(ys))
    s2_rep = np.diag(s_rep).copy()
    quadratic = n >= 1 + d + d * (d + 1) // 2 + 2
    x = design(u, quadratic)
    coef, *_ = np.linalg.lstsq(x, mean, rcond=None)
    dof = n - x.shape[1]
    s2_fit = ((x @ coef - mean) ** 2).sum(axis=0) / dof if dof > 0 else s2_rep.copy()
    cov = s_rep + np.diag(s2_fit + floor ** 2)
    return Surrogate(coef, quadratic, cov, s2_rep, s2_fit, nu)


def log_density(sur: Surrogate, r: np.ndarray) -> np.ndarray:
    """Log density (up to a constant) of residuals ``r`` (k, M) under the noise model: multivariate
    Student t, ``-(nu + M)/2 log(1 + r' C^-1 r / nu)``, or Gaussian ``-r' C^-1 r / 2`` if ``nu`` is inf."""
    chol = np.linalg.cholesky(sur.cov)
    w = np.linalg.solve(chol, np.atleast_2d(r).T)     # (M, k); ||w||^2 = r' C^-1 r
    maha = (w ** 2).sum(axis=0)
    if np.isinf(sur.nu):
        return -0.5 * maha
    return -0.5 * (sur.nu + len(sur.cov)) * np.log1p(maha / sur.nu)


def log_likelihood(sur: Surrogate, u: np.ndarray, y_lab: np.ndarray) -> np.ndarray:
    """Log-likelihood (up to a constant) of the lab vector at points ``u`` (k, d)."""
    return log_density(sur, sur.predict(u) - y_lab)


def sample_posterior(sur: Surrogate, y_lab: np.ndarray, d: int, seed: int) -> np.ndarray:
    """Posterior samples in [0, 1]^d (uniform prior) on the surrogate with emcee (seeded)."""
    import emcee

    def log_prob(u):
        if np.any(u < 0) or np.any(u > 1):
            return -np.inf
        return float(log_likelihood(sur, u[None, :], y_lab)[0])
    walkers = WALKERS_PER_PARAM * d
    rng = np.random.default_rng(seed)
    sampler = emcee.EnsembleSampler(walkers, d, log_prob)
    sampler.random_state = np.random.RandomState(seed).get_state()
    sampler.run_mcmc(rng.uniform(0, 1, (walkers, d)), MCMC_STEPS, progress=False)
    return sampler.get_chain(discard=MCMC_BURN, flat=True)


def summary(priors: list[Prior], u_samples: np.ndarray) -> dict:
    """Posterior mean, standard deviation, 95 % interval (2.5 and 97.5 % quantiles) and correlation."""
    lo = np.array([p.lo for p in priors])
    span = np.array([p.hi - p.lo for p in priors])
    x = lo + u_samples * span
    corr = np.corrcoef(x.T) if x.shape[1] > 1 else np.ones((1, 1))
    return {"params": {p.name: {"unit": p.unit, "prior": [p.lo, p.hi], "mean": float(x[:, i].mean()),
                                "sd": float(x[:, i].std(ddof=1)),
                                "ci95": [float(np.quantile(x[:, i], 0.025)), float(np.quantile(x[:, i], 0.975))]}
                       for i, p in enumerate(priors)},
            "correlation": np.round(corr, 6).tolist(), "samples": int(len(x))}


# ============================================================================ running points
def point_seed(base: int, replicates: int, index: int) -> int:
    """Specimen seed of the first replicate of design point ``index`` (counted over all iterations):
    point ``i`` runs on seeds ``base + R i`` .. ``base + R i + R - 1``, so no two points (and no two
    replicates) share a specimen and a resumed calibration runs the same ones."""
    return base + replicates * index


def _task_list(tests, priors, theta, point_dir: Path, settings: dict, seed: int) -> list[dict]:
    from dem_lab.paths import parse_programme

    replay = {**settings["replay"], "seed": seed}
    text = programme_text(tests, settings["csv_name"], name=point_dir.name, **replay, **overrides(priors, theta))
    point_dir.mkdir(parents=True, exist_ok=True)
    file = point_dir / "replay.toml"
    file.write_text(text, encoding="utf-8")
    prog = parse_programme(text, str(file), "quick")
    return [prog.task(t, point_dir) for t in prog.tests]


def run_tasks(tasks: list[dict], workers: int, dask=None, log=print) -> list[dict]:
    """Run programme test tasks not yet done (no result file): serially, on a spawned process pool
    of ``workers`` (which die with this process), or on a Dask scheduler. Returns their summaries."""
    from dem_lab.paths import run_test
    from dem_lab.paths.runner import die_with_parent, warm_up

    todo = [t for t in tasks if not (Path(t["out"]) / f"{t['test_id']}.nc").exists()]
    if not todo:
        return []
    done = []
    if dask is not None:   # a scheduler address, or "local": a LocalCluster of `workers` processes
        from distributed import Client, LocalCluster

        warm_up(boundary=todo[0]["specimen"].get("boundary", "walls"))
        with contextlib.ExitStack() as stack:
            target = dask if dask != "local" else stack.enter_context(
                LocalCluster(n_workers=workers, threads_per_worker=1))
            client = stack.enter_context(Client(target))
            done = client.gather(client.map(run_test, todo, pure=False))
    elif workers <= 1:
        done = [run_test(t) for t in todo]
    else:
        warm_up(boundary=todo[0]["specimen"].get("boundary", "walls"))
        with cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=die_with_parent,
                                    initargs=(os.getpid(),)) as pool:
            done = list(pool.map(run_test, todo))
    for task, r in zip(todo, done, strict=True):
        log(f"  {r['status']} {Path(task['out']).name}/{r['test_id']} ({r['seconds']:.1f} s)"
            + (f": {r['error']}" if r["status"] != "done" else ""))
    return done


def _prepare_specimens(tasks: list[dict]) -> None:
    """Generate each specimen once in this process, so that the workers only read the library."""
    from dem_lab.paths.runner import specimen_recipe
    from dem_lab.specimen import Specimen

    seen = set()
    for t in tasks:
        recipe = specimen_recipe(t["specimen"], t["specimen"]["seed"])
        key = json.dumps(recipe, sort_keys=True)
        if key not in seen:
            seen.add(key)
            Specimen.paper(**recipe)


def point_observations(tests: list[ReplayTest], point_dir: Path) -> np.ndarray | None:
    """``(R, M)`` compared values of one point (every test's compared rows in order), None if a run failed."""
    parts = []
    try:
        for rt in tests:
            obs = replicate_observations(rt, point_dir)
            mask = _mask(rt)
            parts.append(np.column_stack([obs[k][:, mask[k]] for k in QUANTITIES]))
    except FileNotFoundError:
        return None
    return np.concatenate(parts, axis=1)


def _mask(rt: ReplayTest) -> dict[str, np.ndarray]:
    return {k: np.array([k in s.compare for s in rt.steps]) for k in QUANTITIES}


def lab_vector(tests: list[ReplayTest]) -> tuple[np.ndarray, list[tuple[str, int, str]]]:
    """The lab's compared values in the order of :func:`point_observations`, with (test, row, quantity)."""
    vals, names = [], []
    for rt in tests:
        lab, mask = lab_observations(rt), _mask(rt)
        for k in QUANTITIES:
            vals.append(lab[k][mask[k]])
            names += [(rt.test_id, s.row, k) for s, m in zip(rt.steps, mask[k], strict=True) if m]
    return np.concatenate(vals), names


# ============================================================================ the calibration
def calibrate(csv_path, out, params: str = "b,friction", priors: list[str] | None = None, runs: int = 96,
              iterations: int = 3, replicates: int = 2, workers: int = 1, dask=None, seed: int = 0,
              n: int = DEFAULTS["n"], boundary: str = DEFAULTS["boundary"], specimen_seed: int = DEFAULTS["seed"],
              log=None) -> dict:
    """Calibrate ``params`` to the lab tests of ``csv_path`` in directory ``out`` with at most ``runs``
    DEM runs (tests x replicates x points) over ``iterations`` iterations (module docstring). Run again
    on the same ``out`` it continues where it stopped. Returns the result (also ``out/posterior.json``)."""
    log = log or (lambda msg: print(msg, file=sys.stderr))
    csv_path, out = Path(csv_path), Path(out)
    tests = plan(csv_path)
    pri = parse_priors(params, priors)
    d = len(pri)
    per_point = len(tests) * replicates
    per_iter = runs // (iterations * per_point)
    if replicates < 2:
        raise CalibrationError(f"--replicates {replicates}: the likelihood needs the replicate spread (>= 2)")
    if iterations < 1 or per_iter < 2:
        raise CalibrationError(f"--runs {runs} over {iterations} iterations of {len(tests)} tests x {replicates} "
                               f"replicates gives {per_iter} points per iteration; need at least 2")
    settings = {"csv_name": csv_path.name, "csv_sha256": hashlib.sha256(csv_path.read_bytes()).hexdigest(),
                "params": [p.__dict__ for p in pri], "runs": runs, "iterations": iterations,
                "points_per_iteration": per_iter, "seed": seed,
                "replay": {"n": n, "boundary": boundary, "replicates": replicates, "seed": specimen_seed,
                           "stage_duration_s": DEFAULTS["stage_duration_s"]},
                "specimen_seeds": "point i (over all iterations) on seed + replicates * i + r, r < replicates"}
    out.mkdir(parents=True, exist_ok=True)
    sfile = out / SETTINGS
    if sfile.exists():
        old = json.loads(sfile.read_text(encoding="utf-8"))
        if old != settings:
            raise CalibrationError(f"{out} holds a calibration with other settings ({sfile}); choose another --out")
    else:
        _write_json(sfile, settings)
    y_lab, names = lab_vector(tests)
    floor = np.array([FLOOR[k] for _, _, k in names])
    t0, us, ys, failed, n_runs = time.perf_counter(), [], [], 0, 0
    post_u = None
    for it in range(iterations):
        idir = out / f"iter{it}"
        pfile = idir / "points.json"
        if pfile.exists():
            u_it = np.array(json.loads(pfile.read_text(encoding="utf-8")))
        else:
            u_it = _next_points(it, per_iter, d, seed, post_u)
            idir.mkdir(parents=True, exist_ok=True)
            _write_json(pfile, u_it.tolist())
        thetas = [_theta(pri, u) for u in u_it]
        tasks = [t for j, th in enumerate(thetas)
                 for t in _task_list(tests, pri, th, idir / f"p{j}", settings,
                                     point_seed(specimen_seed, replicates, it * per_iter + j))]
        log(f"iteration {it}: {len(u_it)} points, {len(tasks)} DEM runs")
        _prepare_specimens(tasks)
        run_tasks(tasks, workers, dask, log)
        n_runs += len(tasks)
        for j in range(len(u_it)):   # a finished run removed its checkpoint; drop the folder left empty
            with contextlib.suppress(OSError):
                (idir / f"p{j}" / "checkpoints").rmdir()
        for j, u in enumerate(u_it):
            y = point_observations(tests, idir / f"p{j}")
            if y is None or not np.all(np.isfinite(y)):
                failed += 1
                continue
            us.append(u)
            ys.append(y)
        if len(us) < d + 1:   # a linear surface at least
            raise TooFewPoints(f"{out}: only {len(us)} parameter points have every DEM run done (need {d + 1}); "
                               f"the failed runs' errors are in {idir}/p*/")
        sur = fit_surrogate(np.array(us), np.array(ys), floor)
        post_u = sample_posterior(sur, y_lab, d, seed + 1000 * (it + 1))
        state = {"iteration": it, "points": len(us), **summary(pri, post_u)}
        _write_json(idir / "posterior.json", state)
        log("  posterior: " + ", ".join(f"{k} = {v['mean']:.4g} [{v['ci95'][0]:.4g}, {v['ci95'][1]:.4g}]"
                                        for k, v in state["params"].items()))
    result = _result(pri, tests, np.array(us), np.array(ys), y_lab, names, sur, post_u, out)
    result.update({"dem_runs": n_runs, "failed_points": failed, "points": len(us),
                   "specimen_seeds": [specimen_seed, point_seed(specimen_seed, replicates, iterations * per_iter) - 1],
                   "wall_time_s_this_session": time.perf_counter() - t0, "settings": settings})
    _write_json(out / "posterior.json", result)
    return result


def _theta(pri: list[Prior], u) -> list[float]:
    return [float(f"{p.lo + float(x) * (p.hi - p.lo):.8g}") for p, x in zip(pri, u, strict=True)]


def _next_points(it: int, k: int, d: int, seed: int, post_u) -> np.ndarray:
    """Iteration 0: a scrambled Sobol design over the prior box; later: draws from the posterior samples."""
    if it == 0 or post_u is None:
        import warnings

        from scipy.stats import qmc
        with warnings.catch_warnings():   # the first k points of the sequence, k not a power of 2: still a design
            warnings.filterwarnings("ignore", "The balance properties", UserWarning)
            return qmc.Sobol(d, scramble=True, seed=seed).random(k)
    rng = np.random.default_rng(seed + it)
    return post_u[rng.choice(len(post_u), size=k, replace=False)]


def _result(pri, tests, us, ys, y_lab, names, sur, post_u, out: Path) -> dict:
    """Posterior summary, RMSE per quantity, the best evaluated point and the predictive band."""
    res = summary(pri, post_u)
    # best evaluated point: the highest likelihood of the DEM's own replicate means
    ll = log_density(sur, ys.mean(axis=1) - y_lab)
    best = int(np.argmax(ll))
    best_mean = ys[best].mean(axis=0)
    u_mean = np.clip(post_u.mean(axis=0), 0, 1)
    at_mean = sur.predict(u_mean)[0]
    rng = np.random.default_rng(0)
    draws = sur.predict(post_u[rng.choice(len(post_u), size=min(400, len(post_u)), replace=False)])
    noise = np.sqrt(sur.var)
    band_lo = np.quantile(draws, 0.025, axis=0) - 1.96 * noise
    band_hi = np.quantile(draws, 0.975, axis=0) + 1.96 * noise
    kinds = np.array([k for _, _, k in names])
    rmse = {k: {"posterior_mean_surrogate": float(np.sqrt(np.mean((at_mean[kinds == k] - y_lab[kinds == k]) ** 2))),
                "best_dem_point": float(np.sqrt(np.mean((best_mean[kinds == k] - y_lab[kinds == k]) ** 2)))}
            for k in QUANTITIES if (kinds == k).any()}
    res.update({"rmse": rmse, "best_point": {"theta": _theta(pri, us[best]), "log_likelihood": float(ll[best])},
                "noise_sd": {"replicate": np.sqrt(sur.s2_rep).tolist(), "surface": np.sqrt(sur.s2_fit).tolist()},
                "noise_model": {"likelihood": "gaussian" if np.isinf(sur.nu) else "student_t", "nu": float(sur.nu),
                                "cov": "S_rep (Ledoit-Wolf, towards its diagonal) + diag(s2_fit + floor^2)"},
                "observations": [{"test_id": t, "row": r, "quantity": k, "lab": float(y_lab[i]),
                                  "fit": float(at_mean[i]), "band": [float(band_lo[i]), float(band_hi[i])],
                                  "best_dem": float(best_mean[i])} for i, (t, r, k) in enumerate(names)]})
    return res
