"""The command line of examples/train_ppo.py and the held-out statistics it uses (``dem_lab.envs.evaluation``);
no training: SB3 is not needed here."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest
from dem_lab.envs import evaluation

_PATH = Path(__file__).resolve().parents[1] / "examples" / "train_ppo.py"
_spec = importlib.util.spec_from_file_location("train_ppo_example", _PATH)
ex = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ex)


def test_seed_sets_are_ranges_and_lists():
    assert evaluation.parse_seeds("0-7") == tuple(range(8))
    assert evaluation.parse_seeds("8, 9,12-15") == (8, 9, 12, 13, 14, 15)
    assert evaluation.parse_seeds("3,1,3") == (1, 3)


@pytest.mark.parametrize("bad", ["", "a", "5-3", "-1", "1-", "0-7,x"])
def test_bad_seed_sets_are_refused(bad):
    with pytest.raises(ValueError, match="seed set"):
        evaluation.parse_seeds(bad)


def test_overlapping_train_and_eval_seeds_are_refused_naming_the_shared_ones():
    assert evaluation.disjoint_seed_sets("0-7", "8-15") == (tuple(range(8)), tuple(range(8, 16)))
    with pytest.raises(ValueError, match=r"share specimen seeds \[6, 7\]"):
        evaluation.disjoint_seed_sets("0-7", "6-9")


def test_env_keywords_are_python_literals_or_strings():
    kw = ex.parse_env_keywords(["n=120", "boundary=periodic", "stress_tol=0.03", "specimen_seeds=(1, 2)"])
    assert kw == {"n": 120, "boundary": "periodic", "stress_tol": 0.03, "specimen_seeds": (1, 2)}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        ex.parse_env_keywords(["periodic"])


def test_env_keywords_reach_the_env_config_which_refuses_unknown_ones():
    args = ex.build_parser().parse_args(["--n", "120", "--env", "max_dem_steps=30000"])
    assert ex.env_keywords(args) == {"task": "min_collapse", "max_dem_steps": 30000, "n": 120}
    with pytest.raises(ValueError, match="no_such_keyword"):
        ex.env_keywords(ex.build_parser().parse_args(["--env", "no_such_keyword=1"]))
    with pytest.raises(ValueError, match="--train-seeds"):
        ex.env_keywords(ex.build_parser().parse_args(["--env", "specimen_seeds=(1,)"]))
    with pytest.raises(ValueError, match="--task"):
        ex.env_keywords(ex.build_parser().parse_args(["--env", "task=avoid_failure"]))


@pytest.mark.parametrize("option, value", [("--gamma", "0"), ("--gamma", "1.5"), ("--learning-rate", "0"),
                                           ("--ent-coef", "-0.1"), ("--time-budget", "0"), ("--batch-size", "0"),
                                           ("--n-epochs", "0")])
def test_bad_ppo_settings_are_refused_naming_the_option(option, value):
    with pytest.raises(ValueError, match=option):
        ex.env_keywords(ex.build_parser().parse_args([option, value]))


def test_interval_is_the_student_t_interval_of_the_mean():
    # 3 values, sample sd 1: half width t(0.975, 2) / sqrt(3), t(0.975, 2) = 4.302653 (tabulated to 3 decimals)
    s = evaluation.interval([1.0, 2.0, 3.0])
    assert s["mean"] == pytest.approx(2.0)
    assert s["high"] - s["mean"] == pytest.approx(4.302653 / math.sqrt(3), rel=2e-4)
    assert s["mean"] - s["low"] == pytest.approx(4.302653 / math.sqrt(3), rel=2e-4)
    one = evaluation.interval([0.5])
    assert one["mean"] == 0.5 and math.isnan(one["low"]) and math.isnan(one["high"])


def test_episode_ends_are_classified_in_order_error_failure_success_truncation():
    assert evaluation.episode_end({"error": "StageError: ...", "failure": "cell error"}, False) == "cell error"
    assert evaluation.episode_end({"failure": "stress ratio (commanded)", "is_success": False}, False) == \
        "stress ratio (commanded)"
    assert evaluation.episode_end({"is_success": True}, False) == "success"
    assert evaluation.episode_end({"is_success": False}, True) == "truncated"


def test_summary_counts_ends_and_json_has_no_nan():
    eps = [{"return": 1.0, "collapse_strain": 0.002, "success": True, "end": "success"},
           {"return": -1.0, "collapse_strain": 0.0, "success": False, "end": "truncated"},
           {"return": 2.0, "collapse_strain": 0.004, "success": True, "end": "success"}]
    s = ex.summarise(eps)
    assert s["ends"] == {"success": 2, "truncated": 1}
    assert s["success"] == pytest.approx(2 / 3)
    assert s["collapse_strain"]["mean"] == pytest.approx(0.002)
    assert ex.finite_or_none({"a": [math.nan, 1.0], "b": {"c": math.inf}}) == {"a": [None, 1.0], "b": {"c": None}}
