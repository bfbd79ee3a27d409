"""Flexible-network invariants (thesis §4-1, §4-2), batching (ch. 8) and the loop."""

import threading

import numpy as np
import pytest
import torch

from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.config import ExperimentConfig
from flexrl_core.runs import train
from flexrl_core.trainers import make_trainer
from flexrl_core.trainers.ddpg import DDPGTrainer

# small networks keep these tests fast; the invariants do not depend on sizes
SMALL = dict(
    actor_hidden=16, critic_hidden=24, critic_column_hidden=12, batch_size=16, warmup_episodes=1
)


def twin_config(twin_curriculum, **kw):
    base = dict(
        task="twin_pendulums", curriculum=twin_curriculum, episodes=4, experiments=2, **SMALL
    )
    base.update(kw)
    return ExperimentConfig(**base)


def random_states(rng, E, N, S=6):
    return rng.normal(size=(E, N, S)) * 2.0


MASKED_STATES = [2, 3, 5]  # p2/cos, p2/sin, p2/ang_vel: closed in stage 0
MASKED_CRITIC_INPUTS = [2, 3, 5, 7]  # ... and p2/torque


@pytest.mark.parametrize("critic", ["single", "multi_column", "progressive"])
def test_outputs_ignore_masked_inputs_within_a_stage(twin_curriculum, critic):
    """Invariant 1: within a stage, changing masked inputs changes no output."""
    agent = DDPGAgent(twin_config(twin_curriculum, critic=critic))
    rng = np.random.default_rng(0)
    s = random_states(rng, 2, 32)
    a = rng.uniform(-5, 5, size=(2, 32, 2))
    s_other, a_other = s.copy(), a.copy()
    s_other[..., MASKED_STATES] = rng.normal(size=(2, 32, 3)) * 10
    a_other[..., 1] = rng.uniform(-5, 5, size=(2, 32))
    np.testing.assert_array_equal(agent.act(s), agent.act(s_other))
    np.testing.assert_array_equal(agent.q_value(s, a), agent.q_value(s_other, a_other))
    # and the open inputs do matter
    s_open = s.copy()
    s_open[..., 0] += 1.0
    assert not np.allclose(agent.q_value(s, a), agent.q_value(s_open, a))


def first_layers(agent):
    return agent.learners.actor.net.weights[0], agent.learners.critic.net.weights[0]


@pytest.mark.parametrize("critic", ["single", "multi_column", "progressive"])
def test_weights_from_masked_inputs_stay_exactly_zero_under_adam(twin_curriculum, critic):
    """Invariant 2: hundreds of Adam updates leave weights from closed inputs at 0."""
    cfg = twin_config(twin_curriculum, critic=critic, episodes=6, actor_lr=1e-2, critic_lr=1e-2)
    trainer = DDPGTrainer(cfg)
    trainer.enter_stage(0)
    trainer.run_episode(learn=False)
    w_actor0 = first_layers(trainer.agent)[0].detach().clone()
    for _ in range(3):
        trainer.run_episode(learn=True)  # 120 updates at a large learning rate
    w_actor, w_critic = (w.detach() for w in first_layers(trainer.agent))
    # (E, C, in, H): rows of closed inputs are exactly zero in every column
    assert torch.count_nonzero(w_actor[:, :, MASKED_STATES]) == 0
    assert torch.count_nonzero(w_critic[:, :, MASKED_CRITIC_INPUTS]) == 0
    # column 1 (pole 2's torque) is not controlled: it must not have moved at all
    torch.testing.assert_close(w_actor[:, 1], w_actor0[:, 1], rtol=0, atol=0)
    # while open weights did learn
    assert not torch.equal(w_actor[:, 0], w_actor0[:, 0])
    # and Adam's moments for closed weights are zero too, so they cannot start drifting
    opt_state = trainer.agent.learners.actor_opt.state[trainer.agent.learners.actor.net.weights[0]]
    assert torch.count_nonzero(opt_state["exp_avg"][:, :, MASKED_STATES]) == 0


def test_multi_column_actor_starts_without_cross_group_weights(twin_curriculum):
    """Thesis Fig. 3: weights between inputs and columns of different groups start at 0."""
    agent = DDPGAgent(twin_config(twin_curriculum))
    w = agent.learners.actor.net.weights[0].detach()  # (E, C, S, H)
    group0_states = [0, 1, 4]
    assert torch.count_nonzero(w[:, 1, group0_states]) == 0  # pole 1 states -> column 2
    assert torch.count_nonzero(w[:, 0, MASKED_STATES]) == 0
    assert torch.count_nonzero(w[:, 0, group0_states]) > 0


@pytest.mark.parametrize("critic", ["single", "multi_column", "progressive"])
def test_stage_switch_starts_from_the_old_functions(twin_curriculum, critic):
    """Invariant 3: right after a switch, actor and critic outputs for the old entries are
    the stage-0 outputs whatever values the newly observable inputs take."""
    cfg = twin_config(twin_curriculum, critic=critic, actor_lr=1e-2, critic_lr=1e-2)
    trainer = DDPGTrainer(cfg)
    trainer.enter_stage(0)
    trainer.run_episode(learn=False)
    trainer.run_episode(learn=True)
    agent = trainer.agent
    rng = np.random.default_rng(1)
    s = random_states(rng, 2, 64)
    s[..., MASKED_STATES] = 0.0
    a = rng.uniform(-5, 5, size=(2, 64, 2))
    a[..., 1] = 0.0
    q0, pi0 = agent.q_value(s, a), agent.act(s)

    trainer.enter_stage(1)
    for _ in range(3):
        s_new, a_new = s.copy(), a.copy()
        s_new[..., MASKED_STATES] = rng.normal(size=(2, 64, 3)) * 5
        a_new[..., 1] = rng.uniform(-5, 5, size=(2, 64))
        np.testing.assert_allclose(agent.q_value(s_new, a_new), q0, rtol=0, atol=1e-5)
        np.testing.assert_allclose(agent.act(s_new)[..., 0], pi0[..., 0], rtol=0, atol=1e-6)
    # after training in the new stage the new inputs do matter
    trainer.run_episode(learn=True)
    s_new[..., MASKED_STATES] = 3.0
    assert not np.allclose(agent.q_value(s_new, a_new), agent.q_value(s, a_new), atol=1e-6)


def test_masked_actions_sent_to_the_task_are_zero(twin_curriculum):
    """Invariant 4: the uncontrolled torque reaching the task is exactly zero, in training,
    warm-up and evaluation; the replay stores masked transitions."""
    trainer = DDPGTrainer(twin_config(twin_curriculum, episodes=3))
    trainer.run(lambda e: None)
    sent = np.concatenate(trainer.task.sent_actions)
    steps0 = 40 * 3  # warm-up + 2 episodes of stage 0
    assert np.all(sent[:steps0, 1] == 0.0) and np.any(sent[:steps0, 0] != 0.0)
    assert np.any(sent[steps0:, 1] != 0.0)  # stage 1 controls it
    # the first evaluation (end of stage 0) runs 40 steps of every evaluation instance
    first_eval = np.concatenate(trainer.eval_task.sent_actions[:40])
    assert np.all(first_eval[:, 1] == 0.0) and np.any(first_eval[:, 0] != 0.0)
    last_eval = np.concatenate(trainer.eval_task.sent_actions[40:])
    assert np.any(last_eval[:, 1] != 0.0)


def test_replay_holds_masked_transitions_and_is_cleared_at_a_switch(twin_curriculum):
    trainer = DDPGTrainer(twin_config(twin_curriculum))
    trainer.enter_stage(0)
    trainer.run_episode(learn=False)
    n = len(trainer.replay)
    assert n == 40
    states = trainer.replay.states[:, :n]
    assert torch.count_nonzero(states[..., MASKED_STATES]) == 0
    assert torch.count_nonzero(trainer.replay.actions[:, :n, 1]) == 0
    trainer.enter_stage(1)
    assert len(trainer.replay) == 0  # thesis §4-2


def test_batched_experiments_equal_separate_runs():
    """Thesis eq. 8-6: E = 3 batched gives each experiment what an E = 1 run with its seed
    gives, within float tolerance."""
    kw = dict(
        task="pendulum", episodes=3, episode_steps=30, eval_interval=3, eval_starts=2, **SMALL
    )
    batched = train(ExperimentConfig(experiments=3, seed=7, **kw))
    for e in range(3):
        alone = train(ExperimentConfig(experiments=1, seed=7 + e, **kw))
        np.testing.assert_allclose(
            np.array(batched.episode_returns)[:, e],
            np.array(alone.episode_returns)[:, 0],
            rtol=1e-4,
            atol=1e-4,
        )
        np.testing.assert_allclose(
            batched.evaluations[-1].returns[e], alone.evaluations[-1].returns[0], rtol=1e-4
        )
        for p_b, p_a in zip(
            batched.agent.learners.actor.parameters(),
            alone.agent.learners.actor.parameters(),
            strict=True,
        ):
            torch.testing.assert_close(p_b[e], p_a[0], rtol=1e-4, atol=1e-5)
    # experiments differ from each other (their seeds differ)
    r = np.array(batched.episode_returns)
    assert not np.allclose(r[:, 0], r[:, 1])


def test_same_seed_same_run():
    kw = dict(task="pendulum", episodes=2, episode_steps=20, experiments=2, **SMALL)
    a, b = train(ExperimentConfig(**kw)), train(ExperimentConfig(**kw))
    assert a.episode_returns == b.episode_returns
    assert a.evaluations[-1].returns == b.evaluations[-1].returns


DECENTRALIZED = {
    "ddpg": dict(algorithm="decentralized"),
    # issue 39 §3: decentralized TD3 and SAC, the same split through their sections
    "td3": dict(algorithm="td3", td3={"decentralized": True}),
    "sac": dict(algorithm="sac", sac={"decentralized": True}),
}


@pytest.mark.parametrize("learner", list(DECENTRALIZED))
def test_decentralized_agents_see_only_their_subtask(learner):
    """Thesis §3-3: one learner per reward component, each with its own states and actions."""
    cfg = ExperimentConfig(
        task="twin_pendulums", episodes=2, experiments=2, **DECENTRALIZED[learner], **SMALL
    )
    trainer = make_trainer(cfg)
    result = trainer.run(lambda e: None)
    assert result.status == "finished"
    agent = trainer.agent
    assert agent.P == 4 and agent.G == 2
    w_actor = agent.learners.actor.net.weights[0].detach()  # (P, C, S, H)
    critics = [agent.learners.critic] + [getattr(agent.learners, "critic2", None)] * (
        learner != "ddpg"
    )
    p1_entries, p2_entries = [0, 1, 4], [2, 3, 5]
    for critic in critics:
        w_critic = critic.net.weights[0].detach()
        assert w_critic.shape[-1] == 12  # Table 4: 100 (here: critic_column_hidden) units
        for e in range(2):
            learner1, learner2 = e * 2, e * 2 + 1
            assert torch.count_nonzero(w_actor[learner1][:, p2_entries]) == 0
            assert torch.count_nonzero(w_actor[learner2][:, p1_entries]) == 0
            assert torch.count_nonzero(w_critic[learner1][:, [*p2_entries, 7]]) == 0
            assert torch.count_nonzero(w_critic[learner2][:, [*p1_entries, 6]]) == 0
    if learner == "sac":  # each sub-agent's entropy target counts its own one action
        assert agent.learners.target_entropy.tolist() == [-1.0] * 4
    # each learner is trained on its own component: learner (e, g)'s stored rewards are,
    # step by step, component g of experiment e as the task returned it (not the total)
    n = len(trainer.replay)
    stored = trainer.replay.rewards[:, :n].cpu().numpy()  # (P, n)
    given = np.stack(trainer.task.given_components)[-n:]  # (n, E, 2), the same steps
    expected = given.transpose(1, 2, 0).reshape(4, n)  # learner e * 2 + g
    np.testing.assert_allclose(stored, expected, rtol=1e-6, atol=1e-7)
    assert not np.allclose(stored[0], given[:, 0].sum(axis=1))  # not the total reward
    # both torques reach the task
    sent = np.concatenate(trainer.task.sent_actions)
    assert np.any(sent[:, 0] != 0) and np.any(sent[:, 1] != 0)


def test_multi_column_critic_keeps_groups_apart(twin_curriculum):
    """Thesis Fig. 5-2: a group's inputs connect to its own column only, even in stage 1."""
    cfg = twin_config(twin_curriculum, critic="multi_column", episodes=4, critic_lr=1e-2)
    trainer = DDPGTrainer(cfg)
    trainer.run(lambda e: None)
    w = trainer.agent.learners.critic.net.weights[0].detach()  # (E, C=2, in, H)
    group0 = [0, 1, 4, 6]
    group1 = [2, 3, 5, 7]
    assert torch.count_nonzero(w[:, 0, group1]) == 0
    assert torch.count_nonzero(w[:, 1, group0]) == 0
    assert torch.count_nonzero(w[:, 1, group1]) > 0  # learned in stage 1


def test_progressive_critic_laterals_start_at_zero_and_learn(twin_curriculum):
    cfg = twin_config(twin_curriculum, critic="progressive", episodes=4, critic_lr=1e-2)
    trainer = DDPGTrainer(cfg)
    laterals = trainer.agent.learners.critic.net.laterals
    assert all(torch.count_nonzero(lat) == 0 for lat in laterals)
    trainer.run(lambda e: None)
    lat = laterals[0].detach()  # (E, C*H, C*H)
    H = 12
    assert torch.count_nonzero(lat[:, :H, H:]) > 0  # column 0 -> column 1 learned
    assert torch.count_nonzero(lat[:, H:, :H]) == 0  # never backwards
    assert torch.count_nonzero(lat[:, :H, :H]) == 0


def test_events_and_evaluation_schedule(twin_curriculum):
    events = []
    cfg = twin_config(twin_curriculum, episodes=5, eval_interval=2, eval_starts=3)
    result = train(cfg, on_event=events.append)
    kinds = [e.kind for e in events]
    assert kinds[0] == "started" and kinds[-1] == "ended"
    assert events[-1].status == "finished" and result.episodes == 5
    assert [e.episode for e in events if e.kind == "episode"] == [0, 1, 2, 3, 4]
    # every 2 episodes, at the end of stage 0 (episode 1) and at the end of the run
    assert [e.episode for e in events if e.kind == "evaluation"] == [1, 3, 4]
    switches = [e for e in events if e.kind == "stage"]
    assert [(s.episode, s.stage) for s in switches] == [(2, 1)]
    ev = next(e for e in events if e.kind == "evaluation")
    assert len(ev.returns) == 2 and len(ev.components[0]) == 2
    np.testing.assert_allclose(np.sum(ev.components, axis=1), ev.returns)


def test_stop_ends_the_run_at_an_episode_boundary(twin_curriculum):
    stop = threading.Event()

    def on_event(event):
        if event.kind == "episode" and event.episode == 1:
            stop.set()

    result = train(twin_config(twin_curriculum, episodes=4), on_event=on_event, stop=stop)
    assert result.status == "cancelled" and result.episodes == 2


def test_nan_marks_the_run_diverged_with_episode_and_experiment(twin_curriculum):
    """A NaN in training is reported, not trained on silently."""
    events = []
    trainer = DDPGTrainer(twin_config(twin_curriculum, episodes=4, experiments=3))
    real_step = trainer.task.step

    def step_with_nan(actions):
        out = real_step(actions)
        if len(trainer.task.sent_actions) > 40 * 2:  # from episode 1 on (after warm-up + ep 0)
            out.reward[1] = np.nan
        return out

    trainer.task.step = step_with_nan
    result = trainer.run(events.append)
    assert result.status == "diverged"
    end = events[-1]
    assert end.kind == "ended" and end.status == "diverged" and end.experiment == 1
    assert "episode 1" in end.error


def test_agent_rejects_bad_arrays(twin_curriculum):
    agent = DDPGAgent(twin_config(twin_curriculum))
    with pytest.raises(ValueError, match="states must be shaped"):
        agent.act(np.zeros((2, 4, 5)))
    bad = np.zeros((2, 4, 6))
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        agent.act(bad)


def test_learner_seeds_are_distinct_for_many_subtasks_and_stable_in_experiments():
    """(seed + e, g) -> seed is injective in practice, also with ≥ 16 sub-tasks (a stride
    of 16 made learners (e, 16) and (e + 1, 0) share their weights), and a learner's seed
    does not depend on how many experiments or sub-tasks there are."""
    from flexrl_core.agents.base import learner_seed

    seeds = {learner_seed(s, g) for s in range(40) for g in range(40)}
    assert len(seeds) == 1600
    assert all(0 <= s < 2**62 for s in seeds)
    assert learner_seed(3, 1) == learner_seed(3, 1) != learner_seed(4, 1)
