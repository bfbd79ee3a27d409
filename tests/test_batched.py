"""Runs trained together as one batched learner set (issue 24 §2) store what they store
alone: every metric row, every weight, every Adam moment, equal to the last bit (fp32), and
their checkpoints resume alone or together.

Why exact and not only close: every per-learner computation of the update (the batched
matmuls, the reductions over the minibatch) reads only the learner's own slice, and the
elementwise steps that the kernel computes differently at a tensor's end (Adam's, the
targets' tracking) are run per run's rows (``FusedAdam(segments=...)``)."""

import pytest
import torch
from test_resume import SMALL, _same_adam, assert_same_weights, stored_numbers, twin

from flexrl_core import RunStore
from flexrl_core.agents.shared import (
    LockstepError,
    agents_sharing,
    batch_key,
    group_by_batch_key,
)
from flexrl_core.runs import load_agent, train
from flexrl_core.together import train_together
from flexrl_core.trainers.ddpg import DDPGTrainer
from flexrl_core.training import DivergedError

# four of the thesis's recommendations on one curriculum (switch at 2 of 5): one key
CURRICULUM_GROUP = {
    "flexible": twin(),
    "mixed replay": twin(replay_at_switch="mix", seed=11),
    "kickstarting": twin(distill_weight=0.5, distill_decay_episodes=2.0, seed=21),
    "lower noise on learned actions": twin(noise_sigmas=[[0.3, 0.3], [0.1, 0.3]], seed=31),
}
# normal and decentralized DDPG (two learners per experiment, each its own reward) with
# critics of one width: one key
ONE_STAGE_GROUP = {
    "normal": twin(curriculum=None, critic_hidden=SMALL["critic_column_hidden"]),
    "decentralized": twin(algorithm="decentralized", curriculum=None, seed=41),
}


class Stop:
    def __init__(self, after):
        self.after, self.done = after, 0

    def seen(self, event):
        if event.kind == "episode":
            self.done = event.episode + 1

    def is_set(self):
        return self.done >= self.after


def _alone(tmp_path, configs):
    return {name: train(c, data_dir=tmp_path / "alone").run_id for name, c in configs.items()}


@pytest.mark.parametrize(
    "group", [CURRICULUM_GROUP, ONE_STAGE_GROUP], ids=["curricula", "one stage"]
)
def test_runs_trained_together_store_what_they_store_alone(tmp_path, group):
    assert len(group_by_batch_key(list(group.values()))) == 1
    alone = _alone(tmp_path, group)
    results = train_together(list(group.values()), data_dir=tmp_path / "together")
    assert [r.status for r in results] == ["finished"] * len(group)
    for (name, solo_id), result in zip(alone.items(), results, strict=True):
        a = stored_numbers(tmp_path / "alone", solo_id)
        b = stored_numbers(tmp_path / "together", result.run_id)
        assert a[0] == b[0] == "finished", name
        assert a[1] == b[1], f"{name}: the stored metrics differ"
        assert_same_weights(a[2], b[2])
        _same_adam(a[2], b[2], name)


def test_a_group_stopped_midway_resumes_together_or_alone_exactly(tmp_path):
    """Stopped after 3 of 5 episodes (after the switch), one run resumes alone and the
    others together: all equal their uninterrupted runs."""
    group = dict(list(CURRICULUM_GROUP.items())[:3])
    alone = _alone(tmp_path, group)
    data = tmp_path / "together"
    stops = [Stop(3) for _ in group]
    first = train_together(
        list(group.values()), data_dir=data, stops=stops, on_events=[s.seen for s in stops]
    )
    assert [r.status for r in first] == ["cancelled"] * 3 and {r.episodes for r in first} == {3}
    ids = [r.run_id for r in first]
    assert train(None, data_dir=data, run_id=ids[0]).status == "finished"
    rest = train_together([None, None], data_dir=data, run_ids=ids[1:])
    assert [r.status for r in rest] == ["finished", "finished"]
    for (name, solo_id), run_id in zip(alone.items(), ids, strict=True):
        a = stored_numbers(tmp_path / "alone", solo_id)
        b = stored_numbers(data, run_id)
        assert a[1] == b[1], f"{name}: the stored metrics differ"
        assert_same_weights(a[2], b[2])
        _same_adam(a[2], b[2], name)
    with RunStore(data) as store:
        resumed = [e for i in ids for e in store.events_after(i) if e.kind == "resumed"]
    assert len(resumed) == 3 and all(e.data["exact"] for e in resumed)


def test_a_run_checkpointed_alone_joins_a_group_exactly(tmp_path):
    group = dict(list(CURRICULUM_GROUP.items())[:2])
    alone = _alone(tmp_path, group)
    data = tmp_path / "mixed"
    ids = []
    for c in group.values():
        stop = Stop(2)
        ids.append(train(c, data_dir=data, stop=stop, on_event=stop.seen).run_id)
    assert [r.status for r in train_together([None, None], data_dir=data, run_ids=ids)] == [
        "finished",
        "finished",
    ]
    for solo_id, run_id in zip(alone.values(), ids, strict=True):
        assert stored_numbers(tmp_path / "alone", solo_id)[1] == stored_numbers(data, run_id)[1]


def test_a_diverged_run_leaves_and_the_others_train_on_exactly(tmp_path, monkeypatch):
    group = dict(list(CURRICULUM_GROUP.items())[:3])
    alone = _alone(tmp_path, group)
    real = DDPGTrainer.check_finite
    doomed = group["mixed replay"]

    def nan_in_episode_1(self, episode, critic_loss, returns):
        if self.config is doomed and episode == 1:
            raise DivergedError(episode, 0, "critic loss")
        real(self, episode, critic_loss, returns)

    monkeypatch.setattr(DDPGTrainer, "check_finite", nan_in_episode_1)
    results = train_together(list(group.values()), data_dir=tmp_path / "together")
    assert [r.status for r in results] == ["finished", "diverged", "finished"]
    for name, result in zip(group, results, strict=True):
        if name == "mixed replay":
            continue
        a = stored_numbers(tmp_path / "alone", alone[name])
        assert a[1] == stored_numbers(tmp_path / "together", result.run_id)[1], name


def test_a_failing_run_is_failed_and_raised_after_the_others_end(tmp_path, monkeypatch):
    group = dict(list(CURRICULUM_GROUP.items())[:2])
    doomed = group["mixed replay"]
    real = DDPGTrainer.check_finite

    def broken(self, episode, critic_loss, returns):
        if self.config is doomed and episode == 2:
            raise RuntimeError("a bug in the trainer")
        real(self, episode, critic_loss, returns)

    monkeypatch.setattr(DDPGTrainer, "check_finite", broken)
    with pytest.raises(RuntimeError, match="a bug in the trainer"):
        train_together(list(group.values()), data_dir=tmp_path)
    with RunStore(tmp_path) as store:
        runs = sorted(store.list_runs(), key=lambda r: r.created_at)
        assert [r.status for r in runs] == ["finished", "failed"]


def test_configs_that_cannot_share_are_refused_by_name():
    normal, flexible = ONE_STAGE_GROUP["normal"], CURRICULUM_GROUP["flexible"]
    assert batch_key(normal) != batch_key(flexible)  # a switch at episode 2 in one only
    with pytest.raises(ValueError, match="equal network shapes"):
        agents_sharing([normal, flexible])
    wider = twin(actor_hidden=SMALL["actor_hidden"] * 2)
    assert group_by_batch_key([flexible, wider, twin(seed=5)]) == [[0, 2], [1]]


def test_runs_at_different_episodes_cannot_start_together(tmp_path):
    group = list(CURRICULUM_GROUP.values())[:2]
    stop = Stop(2)
    ahead = train(group[0], data_dir=tmp_path, stop=stop, on_event=stop.seen).run_id
    with pytest.raises(LockstepError, match="same episode"):
        train_together([None, group[1]], data_dir=tmp_path, run_ids=[ahead, None])
    with RunStore(tmp_path) as store:  # nothing lost: both resumable
        assert {r.status for r in store.list_runs()} == {"interrupted"}
    # the run that was ahead still resumes, exactly where it was
    assert train(None, data_dir=tmp_path, run_id=ahead).status == "finished"


def test_checkpoints_of_a_group_load_as_a_run_of_their_own(tmp_path):
    results = train_together(list(ONE_STAGE_GROUP.values()), data_dir=tmp_path)
    for result, config in zip(results, ONE_STAGE_GROUP.values(), strict=True):
        agent = load_agent(tmp_path, result.run_id)
        learners_per_experiment = 2 if config.algorithm == "decentralized" else 1
        expected = config.experiments * learners_per_experiment
        assert expected == agent.P
        rows = agent.learners.state_dict()
        assert rows["actor"]["net.weights.0"].shape[0] == agent.P
        assert torch.isfinite(rows["critic"]["net.weights.0"]).all()
