"""``dem-lab calibrate``: the surrogate, the likelihood and the posterior against naive references, the
input checks, and a calibration killed with SIGKILL that resumes to the posterior of an uninterrupted one."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dem_lab.calibration import calibrate as cal
from dem_lab.cli import main

TINY = """# SYNTHETIC - a one-row wetting at 1 kPa, for the resume test; not laboratory data
test_id,stage,p [kPa],q [kPa],s [kPa],e [1],eps1 [%],eps3 [%],epsv [%]
I,compress,1,0,147,0.25,0,0,0
I,wet,1,0,0,0.24,0.5,0.5,1.0
"""


def test_surface_recovers_a_quadratic_and_pools_the_replicate_variance():
    rng = np.random.default_rng(1)
    u = rng.uniform(0, 1, (12, 2))
    truth = 0.3 + 0.5 * u[:, 0] - 0.2 * u[:, 1] + 0.7 * u[:, 0] * u[:, 1] - 0.4 * u[:, 1] ** 2
    offsets = np.array([-0.01, 0.01])            # every point's two replicates: mean exact, variance 2e-4
    ys = (truth[:, None] + offsets[None, :])[:, :, None]
    sur = cal.fit_surrogate(u, ys, floor=np.array([0.0]))
    assert sur.quadratic
    v = rng.uniform(0, 1, (5, 2))
    want = 0.3 + 0.5 * v[:, 0] - 0.2 * v[:, 1] + 0.7 * v[:, 0] * v[:, 1] - 0.4 * v[:, 1] ** 2
    np.testing.assert_allclose(sur.predict(v)[:, 0], want, atol=1e-10)
    naive_var = np.mean([np.var(ys[i, :, 0], ddof=1) for i in range(len(u))])
    assert sur.s2_rep[0] == pytest.approx(naive_var)
    assert sur.s2_fit[0] == pytest.approx(0.0, abs=1e-20)
    assert sur.var[0] == pytest.approx(naive_var)     # one specimen's variance: the lab file is one specimen


def test_gaussian_likelihood_is_the_sum_written_out():
    sur = cal.Surrogate(coef=np.array([[1.0, 2.0], [0.5, -1.0], [0.0, 3.0]]), quadratic=False,
                        cov=np.diag([0.04, 0.25]), s2_rep=np.zeros(2), s2_fit=np.zeros(2), nu=np.inf)
    u = np.array([[0.2, 0.7]])
    mu = [1.0 + 0.5 * 0.2 + 0.0 * 0.7, 2.0 - 1.0 * 0.2 + 3.0 * 0.7]
    y = np.array([1.3, 2.0])
    naive = -0.5 * ((mu[0] - y[0]) ** 2 / 0.04 + (mu[1] - y[1]) ** 2 / 0.25)
    assert cal.log_likelihood(sur, u, y)[0] == pytest.approx(naive)


@pytest.mark.parametrize("nu", [cal.T_DOF, 2.5, np.inf])
def test_likelihood_matches_scipy_multivariate_t_and_normal(nu):
    """A correlated 3-value case: differences of the log-likelihood between points (it is defined up to
    a constant) equal scipy's multivariate t (or normal) log density at the surface's predictions."""
    from scipy import stats

    rng = np.random.default_rng(4)
    a = rng.normal(size=(3, 3))
    cov = a @ a.T + 0.1 * np.eye(3)
    coef = rng.normal(size=(3, 3))                     # linear surface in 2 parameters, 3 quantities
    sur = cal.Surrogate(coef=coef, quadratic=False, cov=cov, s2_rep=np.zeros(3), s2_fit=np.zeros(3), nu=nu)
    y = rng.normal(size=3)
    u = rng.uniform(0, 1, (6, 2))
    mu = np.column_stack([np.ones(6), u]) @ coef
    ref = (stats.multivariate_normal(mean=y, cov=cov).logpdf(mu) if np.isinf(nu)
           else stats.multivariate_t(loc=y, shape=cov, df=nu).logpdf(mu))
    got = cal.log_likelihood(sur, u, y)
    np.testing.assert_allclose(got - got[0], ref - ref[0], rtol=1e-10, atol=1e-10)


def test_replicate_covariance_is_one_specimens_and_shrunk_as_written_out():
    """The pooled covariance from the replicates' contrasts is one specimen's (not the variance of a
    mean), and its shrinkage is the Ledoit-Wolf formula computed naively sample by sample."""
    rng = np.random.default_rng(5)
    n, reps, m = 40, 3, 4
    true = np.array([[1.0, 0.6, 0.0, 0.0], [0.6, 1.0, 0.0, 0.0], [0.0, 0.0, 4.0, 0.0], [0.0, 0.0, 0.0, 0.25]])
    ys = rng.normal(size=(n, 1, m)) * 5 + rng.multivariate_normal(np.zeros(m), true, size=(n, reps))
    x = cal.replicate_contrasts(ys)
    assert x.shape == (n * (reps - 1), m)
    pooled = sum(np.cov(ys[i].T, ddof=1) for i in range(n)) / n      # naive pooled per-point covariance
    np.testing.assert_allclose(x.T @ x / len(x), pooled, rtol=1e-10)
    # naive Ledoit & Wolf (2004) on the standardised draws, target mu * I
    sd = np.sqrt(np.diag(x.T @ x) / len(x))
    z = x / sd
    s = z.T @ z / len(z)
    mu = np.trace(s) / m
    d2 = np.linalg.norm(s - mu * np.eye(m), "fro") ** 2 / m
    b2 = min(sum(np.linalg.norm(np.outer(zi, zi) - s, "fro") ** 2 / m for zi in z) / len(z) ** 2, d2)
    want = np.diag(sd) @ (b2 / d2 * mu * np.eye(m) + (1 - b2 / d2) * s) @ np.diag(sd)
    got = cal.shrunk_covariance(x)
    np.testing.assert_allclose(got, want, rtol=1e-10)
    np.testing.assert_allclose(np.diag(got), np.diag(pooled), rtol=1e-10)   # the diagonal is kept
    assert 0 < got[0, 1] < pooled[0, 1]                                      # a correlation shrunk, kept
    assert abs(got[0, 1] - 0.6) < 0.2 and np.diag(got) == pytest.approx(np.diag(true), rel=0.35)
    sur = cal.fit_surrogate(rng.uniform(0, 1, (n, 2)), ys, floor=np.zeros(m))
    # the lab specimen's scatter plus the surface's residual variance (the points' own specimens' scatter)
    np.testing.assert_allclose(sur.cov, got + np.diag(sur.s2_fit), rtol=1e-10)


def test_posterior_matches_a_grid_integration():
    """Two linear quantities: the emcee posterior's mean, sd, interval and correlation agree with a
    brute-force grid over the prior box (the naive reference)."""
    sur = cal.Surrogate(coef=np.array([[0.0, 0.0], [1.0, 0.5], [0.0, 1.0]]), quadratic=False,
                        cov=np.diag([0.1 ** 2, 0.08 ** 2]), s2_rep=np.zeros(2), s2_fit=np.zeros(2), nu=np.inf)
    y = np.array([0.45, 0.6])
    priors = [cal.Prior("b", 0.0, 0.02), cal.Prior("friction", 10.0, 30.0)]
    got = cal.summary(priors, cal.sample_posterior(sur, y, 2, seed=3))
    g = np.linspace(0, 1, 401)
    uu = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    w = np.exp(cal.log_likelihood(sur, uu, y))
    w /= w.sum()
    x = np.array([0.0, 10.0]) + uu * np.array([0.02, 20.0])
    mean = w @ x
    sd = np.sqrt(w @ (x - mean) ** 2)
    cov = ((x - mean) * w[:, None]).T @ (x - mean)
    corr = cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1])
    for i, name in enumerate(("b", "friction")):
        p = got["params"][name]
        assert p["mean"] == pytest.approx(mean[i], abs=0.05 * sd[i] * 3)
        assert p["sd"] == pytest.approx(sd[i], rel=0.1)
        order = np.argsort(x[:, i])
        cdf = np.cumsum(w[order])
        lo, hi = x[order, i][np.searchsorted(cdf, 0.025)], x[order, i][np.searchsorted(cdf, 0.975)]
        assert p["ci95"][0] == pytest.approx(lo, abs=0.25 * sd[i])
        assert p["ci95"][1] == pytest.approx(hi, abs=0.25 * sd[i])
    assert got["correlation"][0][1] == pytest.approx(corr, abs=0.08)
    assert corr < -0.3   # the case is correlated, so the check means something


@pytest.mark.parametrize("params,priors,why", [
    ("b,zeta", None, "unknown parameter 'zeta'"),
    ("b,b", None, "distinct names"),
    ("b", ["b=0.03:0.01"], "need finite LO < HI"),
    ("b", ["friction=5:30"], "is not one of --params"),
    ("b", ["b=0.01"], "write NAME=LO:HI"),
])
def test_bad_parameters_and_priors_are_refused(params, priors, why):
    with pytest.raises(cal.CalibrationError, match=why):
        cal.parse_priors(params, priors)


def test_cli_refuses_a_budget_too_small_with_exit_2(tmp_path, capsys):
    f = tmp_path / "lab.csv"
    f.write_text(TINY, encoding="utf-8")
    assert main(["calibrate", str(f), "--params", "b", "--out", str(tmp_path / "c"), "--runs", "4",
                 "--iterations", "2"]) == 2
    assert "gives 1 points per iteration; need at least 2" in capsys.readouterr().err


def _calibrate_args(csv, out) -> list[str]:
    return [str(csv), "--params", "b", "--out", str(out), "--runs", "8", "--iterations", "2",
            "--n", "80", "--workers", "1"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted tiny calibration: 2 iterations of 2 points, 2 replicates of one test each."""
    tmp = tmp_path_factory.mktemp("calibration")
    f = tmp / "lab.csv"
    f.write_text(TINY, encoding="utf-8")
    assert main(["calibrate", *_calibrate_args(f, tmp / "ref")]) == 0
    return f, tmp / "ref"


def test_every_design_point_and_replicate_runs_on_a_specimen_of_its_own(reference):
    """The specimen seeds written in the DEM result files of the whole design are all distinct (no two
    points share a specimen, so the specimen effect is not common to the surface), follow point_seed,
    and are reported in posterior.json."""
    from dem_lab.validation import read_dataset

    _, ref = reference
    seeds = {}
    for it in range(2):
        for j in range(2):
            files = sorted((ref / f"iter{it}" / f"p{j}").glob("*.nc"))
            assert len(files) == 2, files                  # one test, 2 replicates
            seeds[(it, j)] = sorted(int(read_dataset(fn).attrs["seed"]) for fn in files)
    flat = [s for v in seeds.values() for s in v]
    assert len(set(flat)) == len(flat) == 8, seeds
    for (it, j), v in seeds.items():
        first = cal.point_seed(0, 2, it * 2 + j)
        assert v == [first, first + 1]
    assert json.loads((ref / "posterior.json").read_text())["specimen_seeds"] == [0, 7]


def test_point_seeds_are_distinct_for_any_base_and_replicate_count():
    for base in (0, 5, 123):
        for reps in (1, 2, 3):
            seeds = [cal.point_seed(base, reps, i) + r for i in range(30) for r in range(reps)]
            assert len(set(seeds)) == len(seeds) and min(seeds) == base


def test_killed_calibration_resumes_to_the_same_posterior(tmp_path, reference):
    """SIGKILL during the second iteration (its points drawn from the first posterior, a DEM run under
    way), then the same command again: posterior.json equals that of an uninterrupted calibration."""
    f, ref = reference
    out = tmp_path / "killed"
    log = tmp_path / "killed.log"
    with open(log, "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "dem_lab", "calibrate", *_calibrate_args(f, out)],
                                stdout=subprocess.DEVNULL, stderr=err)
        try:
            # the second iteration's directory appears as it starts; its first DEM run takes seconds
            deadline = time.monotonic() + 120
            while not (out / "iter1").exists() and proc.poll() is None:
                assert time.monotonic() < deadline, "the calibration never reached its second iteration"
                time.sleep(0.02)
            assert proc.poll() is None, f"the calibration ended before it was killed:\n{log.read_text()}"
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
    assert not (out / "posterior.json").exists()
    assert (out / "iter0" / "posterior.json").exists()
    assert main(["calibrate", *_calibrate_args(f, out)]) == 0
    a, b = (json.loads((d / "posterior.json").read_text()) for d in (ref, out))
    for r in (a, b):
        r.pop("wall_time_s_this_session")
    assert a == b
    assert a["dem_runs"] == 8 and a["points"] == 4
    assert (out / "calibration.md").exists() and (out / "calibration.png").exists()


def test_dask_local_cluster_reaches_the_posterior_of_the_serial_calibration(tmp_path, reference):
    """``--dask local`` (a LocalCluster of 2 worker processes) runs the same DEM runs as the serial
    calibration, so posterior.json is the same (dask[distributed] is in the test extra)."""
    f, ref = reference
    out = tmp_path / "dask"
    args = _calibrate_args(f, out)
    args[args.index("--workers") + 1] = "2"
    assert main(["calibrate", *args, "--dask", "local"]) == 0
    a, b = (json.loads((d / "posterior.json").read_text()) for d in (ref, out))
    for r in (a, b):
        r.pop("wall_time_s_this_session")
    assert a == b and a["dem_runs"] == 8
