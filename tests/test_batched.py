"""Runs trained together as one batched learner set (issue 24 §2) store what they store
alone: every metric row, every weight, every Adam moment, equal to the last bit (fp32), and
their checkpoints resume alone or together.

Why exact and not only close: every per-learner computation of the update (the batched
matmuls, the reductions over the minibatch) reads only the learner's own slice, and the
elementwise steps that the kernel computes differently at a tensor's end (Adam's, the
targets' tracking) are run per run's rows (``FusedAdam(segments=...)``)."""

import numpy as np
import pytest
import torch
from test_resume import CASES, SMALL, _same_adam, assert_same_weights, stored_numbers, twin

from flexrl_core import RunStore
from flexrl_core.agents.ddpg import DDPGLearners
from flexrl_core.agents.shared import (
    LockstepError,
    agents_sharing,
    batch_key,
    group_by_batch_key,
)
from flexrl_core.runs import load_agent, train
from flexrl_core.together import train_together
from flexrl_core.trainers.ddpg import DDPGTrainer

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


THREE_STAGES = [
    {"start_episode": 0, "states": [1, 1, 0, 0, 1, 0], "actions": [1, 0]},
    {"start_episode": 2, "states": ["*"], "actions": [1, 0]},
    {"start_episode": 3, "states": ["*"], "actions": ["*"]},
]
# kickstarting at two switches, beside a run that does not kickstart (the teacher is one
# module of the group: a run's switch must change no other run's teacher)
KICKSTART_GROUP = {
    "kickstarting, 3 stages": twin(
        curriculum=THREE_STAGES, distill_weight=0.5, distill_decay_episodes=2.0
    ),
    "flexible, 3 stages": twin(curriculum=THREE_STAGES, seed=51),
    "kickstarting harder, 3 stages": twin(
        curriculum=THREE_STAGES, distill_weight=2.0, distill_decay_episodes=1.0, seed=61
    ),
}


def _latest(data, run_id):
    """The latest checkpoint's whole state (the resume part included)."""
    with RunStore(data) as store:
        found = store.latest_good_checkpoint(run_id)
    assert found is not None
    return found[1]


def _alone(tmp_path, configs):
    return {name: train(c, data_dir=tmp_path / "alone").run_id for name, c in configs.items()}


@pytest.mark.parametrize(
    "group",
    [CURRICULUM_GROUP, ONE_STAGE_GROUP, KICKSTART_GROUP],
    ids=["curricula", "one stage", "kickstarting at two switches"],
)
def test_runs_trained_together_store_what_they_store_alone(tmp_path, group, monkeypatch):
    assert len(group_by_batch_key(list(group.values()))) == 1
    alone = _alone(tmp_path, group)
    updates = []  # the shared set's updates: one per step for all runs, not one per run
    real_update = DDPGLearners.update
    monkeypatch.setattr(
        DDPGLearners,
        "update",
        lambda self, batch: updates.append(self.P) or real_update(self, batch),
    )
    results = train_together(list(group.values()), data_dir=tmp_path / "together")
    assert [r.status for r in results] == ["finished"] * len(group)
    learners = sum(r.agent.P for r in results)
    assert updates and set(updates) == {learners}, "the runs did not share one learner set"
    for (name, solo_id), result in zip(alone.items(), results, strict=True):
        a = stored_numbers(tmp_path / "alone", solo_id)
        b = stored_numbers(tmp_path / "together", result.run_id)
        assert a[0] == b[0] == "finished", name
        assert a[1] == b[1], f"{name}: the stored metrics differ"
        assert_same_weights(a[2], b[2])
        _same_adam(a[2], b[2], name)
        assert len(updates) == a[2]["updates"], name
        # the latest checkpoint whole: the replay memory and the kickstarting teacher too
        ra = _latest(tmp_path / "alone", solo_id)["resume"]
        rb = _latest(tmp_path / "together", result.run_id)["resume"]
        assert ra.keys() == rb.keys(), name
        for key in ra["replay"]:
            va, vb = ra["replay"][key], rb["replay"][key]
            assert torch.equal(va, vb) if isinstance(va, torch.Tensor) else va == vb, key
        if "distill_actor" in ra:
            for k, v in ra["distill_actor"].items():
                assert torch.equal(v, rb["distill_actor"][k]), f"{name}: teacher {k}"
        # the result's agent is the run's own, usable after the group has ended
        x = torch.linspace(-1, 1, result.agent.E * 3 * 6).reshape(result.agent.E, 3, 6)
        solo = load_agent(tmp_path / "alone", solo_id)
        assert (result.agent.act(x.numpy()) == solo.act(x.numpy())).all(), name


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


def test_a_run_whose_weights_go_nan_diverges_alone(tmp_path, monkeypatch):
    """Real NaN rows in the shared set (a NaN reward trained on): that run ends diverged,
    naming its experiment, and the others' numbers are still those of alone."""
    group = dict(list(CURRICULUM_GROUP.items())[:2])
    alone = _alone(tmp_path, group)
    doomed = group["mixed replay"]
    real_init = DDPGTrainer.__init__

    def init(self, config, agent=None):
        real_init(self, config, agent)
        if config is doomed:
            real_step = self.task.step
            steps = []

            def step_with_nan(actions):
                out = real_step(actions)
                steps.append(1)
                if len(steps) > 30 * 2:  # from episode 1 on (after warm-up and episode 0)
                    out.reward[1] = np.nan
                return out

            self.task.step = step_with_nan

    monkeypatch.setattr(DDPGTrainer, "__init__", init)
    results = train_together(list(group.values()), data_dir=tmp_path / "together")
    assert [r.status for r in results] == ["finished", "diverged"]
    assert "experiment 1" in results[1].error
    flexible = stored_numbers(tmp_path / "alone", alone["flexible"])
    assert flexible[1] == stored_numbers(tmp_path / "together", results[0].run_id)[1]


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
        # by config, not by creation time: two runs created within one clock tick sort
        # either way (this once failed so under a loaded machine)
        doomed_config = doomed.model_dump(mode="json")
        statuses = sorted((r.config == doomed_config, r.status) for r in store.list_runs())
        assert statuses == [(False, "finished"), (True, "failed")]


def test_configs_that_cannot_share_are_refused_by_name():
    normal, flexible = ONE_STAGE_GROUP["normal"], CURRICULUM_GROUP["flexible"]
    with pytest.raises(ValueError, match="no runs"):
        train_together([])
    dqn = [CASES["dqn (chapter 2)"], CASES["dqn (chapter 2)"].with_overrides(seed=3)]
    with pytest.raises(ValueError, match=r"only DDPG runs .* not dqn"):
        train_together(dqn)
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


def test_runs_loading_their_checkpoints_at_once_each_get_their_own_rows(monkeypatch):
    """Runs resume in their threads at the same moment; state the shared set creates on
    first use (Adam's moments and step counts) must be created once, not once per run,
    losing the rows of all runs but the last. A slower allocation widens the window in
    which another thread runs (without the lock this fails at once)."""
    import threading
    import time

    from flexrl_core.runs import make_trainer

    real_zeros_like = torch.zeros_like

    def slow_zeros_like(*args, **kwargs):
        time.sleep(0.002)
        return real_zeros_like(*args, **kwargs)

    configs = [twin(seed=100 + 10 * k) for k in range(6)]
    states = []
    for c in configs:  # each run's own state after 2 episodes
        trainer = make_trainer(c)
        trainer.run(lambda e: None, Stop(2))
        states.append(trainer.agent.learners.state_dict())
    monkeypatch.setattr(torch, "zeros_like", slow_zeros_like)
    for _ in range(3):
        agents, _lockstep = agents_sharing(configs)
        go = threading.Barrier(len(agents))

        def load(agent, state, go=go):
            go.wait()
            agent.learners.load_state_dict(state)

        threads = [
            threading.Thread(target=load, args=(a, s)) for a, s in zip(agents, states, strict=True)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for agent, state in zip(agents, states, strict=True):
            _same_adam(agent.learners.state_dict(), state, "rows after a concurrent load")


def test_a_group_too_large_for_the_memory_is_refused_before_anything_is_stored(tmp_path):
    from flexrl_core.resources import GroupTooLargeError, estimate_memory

    group = list(CURRICULUM_GROUP.values())
    one = estimate_memory(group[0]).total
    with pytest.raises(GroupTooLargeError, match="4 runs together need about"):
        train_together(group, data_dir=tmp_path, memory_budget=int(2.5 * one))
    with RunStore(tmp_path) as store:
        assert store.list_runs() == []


def test_runs_asking_for_different_computations_stop_the_group_with_a_clear_error():
    """Runs of one key ask for the same computations in the same order; if one does not,
    the group stops (no run trains on a wrong answer) and says which asked for what."""
    import threading

    from flexrl_core.agents.shared import LaneAborted

    agents, lockstep = agents_sharing([twin(), twin(seed=9)])
    states = torch.zeros(agents[0].P, 1, agents[0].learners.S)
    actions = torch.zeros(agents[0].P, 1, agents[0].learners.A)
    raised = []

    def ask(i):
        try:
            if i == 0:
                agents[i].learners.act(states)
            else:
                agents[i].learners.q_value(states, actions)
        except LaneAborted as exc:
            raised.append(exc)
        finally:
            lockstep.leave(i)

    threads = [threading.Thread(target=ask, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    with pytest.raises(LockstepError, match=r"out of step .*run 0: act, run 1: q_value"):
        try:
            lockstep.serve()
        except LockstepError as exc:
            lockstep.abort(exc)
            raise
        finally:
            for t in threads:
                t.join()
    assert len(raised) == 2
