"""Mixture resolution and the robot-unseen guard."""

from __future__ import annotations

from pathlib import Path

import pytest

from otter_exp.config import DataConfig, SuiteMix
from otter_exp.data.mixtures import (
    SuiteCount,
    UnseenLeakError,
    check_mixture,
    find_leaks,
    mixture_tasks,
    resolve,
    suite_objects,
)
from otter_exp.envs.catalog import DEFAULT_SPLIT, Split

DATA_CONF = Path(__file__).resolve().parents[2] / "conf" / "data"


def _cfg(*suites, include_unseen=False, episodes=5):
    mix = [SuiteMix(s, episodes) for s in suites]
    return DataConfig(name="t", mixture=mix, include_unseen=include_unseen)


@pytest.mark.parametrize("option", sorted(p.stem for p in DATA_CONF.glob("*.yaml")))
def test_every_data_option_resolves_and_passes_the_guard(compose, option):
    cfg = compose([f"data={option}"])
    mixture = check_mixture(cfg.data)
    assert [sc.suite for sc in mixture] == [m.suite for m in cfg.data.mixture]
    assert mixture_tasks(mixture)  # every suite has tasks


def test_paper_mixtures_have_the_intended_suites(compose):
    assert [sc.suite for sc in resolve(compose(["data=pnp"]).data)] == ["pnp_train"]
    all_suites = {sc.suite for sc in resolve(compose(["data=all"]).data)}
    assert all_suites == {"pnp_train", "poke_train", "pour_train", "drawer_train"}
    pre = resolve(compose(["data=pretrain"]).data)
    pre_tasks, all_tasks = mixture_tasks(pre), mixture_tasks(resolve(compose(["data=all"]).data))
    assert len(pre_tasks) > len(all_tasks)  # the Open-X analog is broader


@pytest.mark.parametrize("suite", ["pnp_unseen", "pnp_combo", "poke_unseen", "pour_unseen", "drawer_unseen"])
def test_unseen_suites_are_refused_in_robot_data(suite):
    with pytest.raises(UnseenLeakError, match=suite) as err:
        check_mixture(_cfg("pnp_train", suite))
    assert err.value.leaks and all(lk.suite == suite for lk in err.value.leaks)
    assert "include_unseen" in str(err.value)


def test_include_unseen_lets_them_through_on_purpose():
    mixture = check_mixture(_cfg("pnp_train", "pnp_unseen", include_unseen=True))
    assert mixture == [SuiteCount("pnp_train", 5), SuiteCount("pnp_unseen", 5)]


def test_guard_checks_distractors_and_places_too():
    """Under a stricter split, a train suite's distractor pools and places leak, not only targets."""
    strict = Split(seen_colors=("red", "green", "blue"), seen_shapes=("cube", "sphere"), held_out_combos=())
    leaks = find_leaks(suite_objects(["pnp_train"], DEFAULT_SPLIT), strict)
    roles = {lk.role for lk in leaks}
    assert {"target", "distractor", "place distractor"} <= roles
    assert all(not strict.is_seen(lk.color, lk.shape) for lk in leaks)
    assert find_leaks(suite_objects(["pnp_train"], DEFAULT_SPLIT), DEFAULT_SPLIT) == []


def test_bad_mixtures_fail_clearly():
    with pytest.raises(ValueError, match="empty"):
        resolve(DataConfig(name="e", mixture=[]))
    with pytest.raises(ValueError, match="twice"):
        resolve(_cfg("pnp_train", "pnp_train"))
    with pytest.raises(ValueError, match="episodes >= 1"):
        resolve(_cfg("pnp_train", episodes=0))
    with pytest.raises(KeyError, match="known suites"):
        check_mixture(_cfg("pnp_trian"))
