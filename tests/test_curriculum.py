"""Curricula: thesis Definition 1 / eq. 6, Tables 2, 3 and 6-1, and their validation."""

import numpy as np
import pytest

from flexrl_core.curriculum import Curriculum
from flexrl_core.tasks import task_spec

# the real task's entries are in Table 2's column order (tests/test_tasks.py checks them)
TWO_CARTPOLES = task_spec("two_cartpoles")

TABLE_2 = [
    {"start_episode": 0, "states": [1, 1, 1, 0, 0, 0, 1, 1, 0, 0], "actions": [1, 0]},
    {"start_episode": 50, "states": [1] * 10, "actions": [1, 1]},
]


def test_table_2_as_vectors_equals_table_2_as_names():
    by_vector = Curriculum(TWO_CARTPOLES, TABLE_2)
    by_name = Curriculum(
        TWO_CARTPOLES,
        [
            {"start_episode": 0, "states": ["cart1/*"], "actions": ["cart1/force"]},
            {"start_episode": 50, "states": ["*"], "actions": ["*"]},
        ],
    )
    for episode in (0, 49, 50, 400):
        for a, b in zip(by_vector.masks(episode), by_name.masks(episode), strict=True):
            np.testing.assert_array_equal(a, b)


def test_masks_follow_the_episode():
    cu = Curriculum(TWO_CARTPOLES, TABLE_2)
    assert [cu.stage(e) for e in (0, 49, 50, 999)] == [0, 0, 1, 1]
    s0, a0 = cu.masks(49)
    assert s0.tolist() == [1, 1, 1, 0, 0, 0, 1, 1, 0, 0] and a0.tolist() == [1, 0]
    s1, a1 = cu.masks(50)
    assert s1.all() and a1.all()
    assert cu.is_switch(50) and not cu.is_switch(49) and not cu.is_switch(0)
    assert cu.state_groups().tolist() == [0, 0, 0, 1, 1, 1, 0, 0, 1, 1]
    assert cu.action_groups().tolist() == [0, 1]
    assert cu.table() == [
        {"start_episode": 0, "states": TABLE_2[0]["states"], "actions": [1, 0]},
        {"start_episode": 50, "states": [1] * 10, "actions": [1, 1]},
    ]


def test_normal_ddpg_is_the_full_one_stage_curriculum():
    cu = Curriculum.full(TWO_CARTPOLES)
    assert cu.num_stages == 1
    s, a = cu.masks(12345)
    assert s.all() and a.all()


@pytest.mark.parametrize(
    ("stages", "message"),
    [
        ([{"states": ["cart3/*"]}], "'cart3/\\*' matches nothing in task 'two_cartpoles'"),
        ([{"states": [1, 1, 1]}], "states vector has 3 entries"),
        ([{"actions": [1, 0, 1]}], "actions vector has 3 entries"),
        ([{"states": [1, 2, 0, 0, 0, 0, 0, 0, 0, 0]}], "only 0 and 1"),
        ([{"start_episode": 5}], "first stage must start at episode 0"),
        ([{"start_episode": 0}, {"start_episode": 0}], "must be greater than"),
        ([{"start_episode": 0}, {"start_episode": 10}, {"start_episode": 3}], "must be greater"),
        ([{"states": []}], "observes no state"),
        ([{"actions": [0, 0]}], "controls no action"),
        ([{"actions": ["cart1/x"]}], "matches nothing"),  # a state name is not an action
        ([{}, {"start_episode": 5, "actions": ["cart2/force"]}], "closes cart1/force"),
        ([{"start": 0}], "unknown field"),
        ([], "at least one stage"),
        ([{"states": ["cart1/x", 1]}], "mixes names and numbers"),
    ],
)
def test_invalid_curricula_name_the_problem(stages, message):
    with pytest.raises(ValueError, match=message):
        Curriculum(TWO_CARTPOLES, stages)
