"""Suites as data: names, sizes, and the robot-seen / robot-unseen split."""

import pytest

from otter_exp.envs import catalog, tasks
from otter_exp.envs.catalog import Split


def test_named_suites_and_sizes():
    assert set(tasks.list_suites()) == {
        "pnp_train", "pnp_unseen", "pnp_combo", "poke_train", "poke_unseen",
        "pour_train", "pour_unseen", "drawer_train", "drawer_unseen", "pretrain_mix",
    }  # fmt: skip
    assert len(tasks.get_suite("pnp_train")) == 10
    assert len(tasks.get_suite("pnp_unseen")) == 7
    for name in tasks.list_suites():
        suite = tasks.get_suite(name)
        assert len(suite) > 0
        prims = {t.primitive for t in suite.tasks}
        if not name.startswith("pretrain"):
            assert prims == {name.split("_")[0]}
        assert len({t.name for t in suite.tasks}) == len(suite)
        for t in suite.tasks:
            assert len(t.phrasings) >= 2


def test_unknown_suite_lists_known_names():
    with pytest.raises(KeyError, match="known suites: .*pnp_train"):
        tasks.get_suite("pnp_tarin")


def test_unknown_catalog_names_raise():
    with pytest.raises(KeyError, match="known colors"):
        catalog.ObjectSpec("mauve", "cube")
    with pytest.raises(KeyError, match="known shapes"):
        catalog.ObjectSpec("red", "torus")


@pytest.mark.parametrize(
    "split",
    [
        catalog.DEFAULT_SPLIT,
        Split(
            seen_colors=("red", "white", "cyan", "brown", "green", "pink"),
            seen_shapes=("block", "sphere", "ellipsoid", "cube"),
            held_out_combos=(("red", "cube"),),
        ),
    ],
)
def test_robot_data_never_shows_unseen_attributes(split):
    unseen_colors, unseen_shapes = set(split.unseen_colors), set(split.unseen_shapes)
    for name in ("pnp_train", "poke_train", "pour_train", "drawer_train", "pretrain_mix"):
        for t in tasks.get_suite(name, split).tasks:
            for color, shape in t.attributes():
                assert color not in unseen_colors, (name, t.name, color)
                assert shape not in unseen_shapes, (name, t.name, shape)
                assert (color, shape) not in split.held_out_combos, (name, t.name)


def test_unseen_suites_target_unseen_attributes_among_seen_distractors():
    split = catalog.DEFAULT_SPLIT
    kinds = {"color": 0, "shape": 0, "both": 0}
    for t in tasks.get_suite("pnp_unseen").tasks:
        c_new, s_new = t.target[0] in split.unseen_colors, t.target[1] in split.unseen_shapes
        kinds["both" if c_new and s_new else "color" if c_new else "shape"] += 1
        assert all(split.is_seen(c, s) for c, s in t.distractors)
    assert kinds == {"color": 3, "shape": 2, "both": 2}
    for t in tasks.get_suite("pnp_combo").tasks:
        assert t.target in split.held_out_combos
    assert {t.embodiment for t in tasks.get_suite("pretrain_mix").tasks} == {"default", "alt"}
