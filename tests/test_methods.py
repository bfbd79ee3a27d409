"""Issue 15's methods beyond the thesis (Part I §9, ch. 11): per-stage noise, a teacher for
uncontrolled actions, replay kept at a switch, frozen progressive columns, kickstarting,
and the ``episodes_to_threshold_ratio`` statistic. All on the MuJoCo-free twin pendulums."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from flexrl_core.config import ExperimentConfig, validation_problems
from flexrl_core.noise import scheduled_sigma
from flexrl_core.replay import ReplayMemory
from flexrl_core.runs import train
from flexrl_core.studies import stats
from flexrl_core.studies.analysis import summarize_curves
from flexrl_core.studies.verdicts import CurveData
from flexrl_core.tasks.teachers import make_teacher, register_teacher
from flexrl_core.trainers.ddpg import DDPGTrainer

SMALL = dict(
    actor_hidden=16, critic_hidden=24, critic_column_hidden=12, batch_size=16, warmup_episodes=1
)
TEACHER_ACTION = 0.5  # the test teacher's normalised action for every actuator

register_teacher(
    "twin_pendulums", lambda spec: lambda obs: np.full((len(obs), spec.n_actions), TEACHER_ACTION)
)


def twin(twin_curriculum, **kw):
    base = dict(
        task="twin_pendulums",
        curriculum=twin_curriculum,
        episodes=4,
        experiments=2,
        episode_steps=20,
        eval_interval=4,
        eval_starts=2,
        **SMALL,
    )
    base.update(kw)
    return ExperimentConfig(**base)


# -- 1. noise per action group and stage ----------------------------------------------------
def test_scheduled_sigma_follows_each_schedule():
    sig = [[0.3, 0.3], [0.1, 0.4]]
    groups = np.array([0, 1, -1])
    kw = dict(start_sigma=0.3, decay_episodes=10)
    np.testing.assert_allclose(
        scheduled_sigma(sig, groups, 1, 0, schedule="constant", **kw), [0.1, 0.4, 0.3]
    )
    np.testing.assert_allclose(
        scheduled_sigma(sig, groups, 1, 5, schedule="linear", **kw), [0.2, 0.35, 0.3]
    )
    np.testing.assert_allclose(
        scheduled_sigma(sig, groups, 1, 50, schedule="linear", **kw), [0.1, 0.4, 0.3]
    )
    w = 1 - math.exp(-0.5)
    np.testing.assert_allclose(
        scheduled_sigma(sig, groups, 1, 5, schedule="exponential", **kw),
        [0.3 - 0.2 * w, 0.3 + 0.1 * w, 0.3],
    )
    # stage 0 starts from ou_sigma
    np.testing.assert_allclose(
        scheduled_sigma([[0.2, 0.3], sig[1]], groups, 0, 0, schedule="linear", **kw),
        [0.3, 0.3, 0.3],
    )


def test_per_action_sigma_equal_to_ou_sigma_changes_nothing(twin_curriculum):
    base = train(twin(twin_curriculum))
    same = train(twin(twin_curriculum, noise_sigmas=[[0.3, 0.3], [0.3, 0.3]]))
    assert base.episode_returns == same.episode_returns


def test_low_noise_lowers_the_learned_actions_sigma_after_the_switch(twin_curriculum):
    cfg = twin(
        twin_curriculum,
        noise_sigmas=[[0.3, 0.3], [0.05, 0.3]],
        noise_schedule="linear",
        noise_decay_episodes=2,
    )
    trainer = DDPGTrainer(cfg)
    trainer.enter_stage(0)
    assert trainer.noise.sigma.tolist() == [0.3, 0.3]
    trainer.enter_stage(1)  # switch at episode 2
    np.testing.assert_allclose(trainer.noise.sigma, [0.3, 0.3])
    trainer.schedule(3)
    trainer.episode = 3
    trainer.run_episode(learn=False)  # the σ the episode explored with, not only scheduled
    np.testing.assert_allclose(trainer.noise.sigma, [0.175, 0.3])
    trainer.noise.reset(2000)
    x = np.array([trainer.noise.sample()[0] for _ in range(2000)])  # (T, A), experiment 0
    assert x[:, 0].std() < 0.75 * x[:, 1].std()  # OU std ∝ σ: 0.175 / 0.3 = 0.58


def test_the_schedule_and_the_per_episode_decay_compose(twin_curriculum):
    """Table A-6's per-episode decay (``exploration_decay``) multiplies issue 15's per-action
    σ; once the decay's σ replaced the schedule's in every episode, and the low-noise presets
    trained exactly as flexible DDPG (measured: bit-identical Reacher curves)."""
    cfg = twin(
        twin_curriculum,
        noise_sigmas=[[0.3, 0.3], [0.1, 0.3]],
        exploration_decay=0.5,
    )
    trainer = DDPGTrainer(cfg)
    trainer.enter_stage(1)
    trainer.schedule(3)
    trainer.episode = 3
    trainer.run_episode(learn=False)
    np.testing.assert_allclose(trainer.noise.sigma, np.array([0.1, 0.3]) * 0.5**3)
    low = train(twin(twin_curriculum, noise_sigmas=[[0.3, 0.3], [0.05, 0.3]]))
    assert low.episode_returns != train(twin(twin_curriculum)).episode_returns


# -- 2. a teacher for the actions not yet controlled ------------------------------------------
def test_teacher_drives_masked_actions_and_the_replay_stores_what_was_executed(
    twin_curriculum,
):
    trainer = DDPGTrainer(twin(twin_curriculum, teacher="scripted"))
    trainer.enter_stage(0)
    trainer.task.sent_actions.clear()
    trainer.run_episode(learn=True)
    sent = np.concatenate(trainer.task.sent_actions)  # (steps * E, A) in task units
    high = trainer.spec.action_high[1]
    np.testing.assert_allclose(sent[:, 1], TEACHER_ACTION * high, rtol=1e-6)
    n = len(trainer.replay)
    stored = trainer.replay.actions[:, :n]
    torch.testing.assert_close(stored[..., 1], torch.full_like(stored[..., 1], TEACHER_ACTION))
    assert torch.count_nonzero(trainer.replay.states[:, :n, [2, 3, 5]]) > 0  # unmasked
    # thesis §4-1 still holds: what the networks saw was masked, closed weights stay zero
    w_actor = trainer.agent.learners.actor.net.weights[0]  # (P, C, S, H)
    assert torch.count_nonzero(w_actor[:, :, [2, 3, 5]]) == 0
    w_critic = trainer.agent.learners.critic.net.weights[0]
    assert torch.count_nonzero(w_critic[:, :, [2, 3, 5, 7]]) == 0


def test_cartpole_teacher_swings_the_pole_up():
    from flexrl_core.tasks import make_task

    task, teacher = make_task("cartpole", 4), make_teacher("cartpole")
    obs = task.reset([np.random.default_rng(i) for i in range(4)])
    highest = -1.0
    for _ in range(400):
        obs, _, _ = task.step(teacher(obs))
        highest = max(highest, float(obs[:, 1].max()))
    assert highest > 0.9  # pole_cos: from hanging (-1) to near upright


# -- 3. keeping the replay at a switch ----------------------------------------------------
def test_mixed_sampling_takes_the_asked_share_from_earlier_stages():
    rngs = [np.random.default_rng(s) for s in (1, 2)]
    mem = ReplayMemory(2, 64, 1, 1, rngs, torch.device("cpu"))
    for i in range(30):
        mem.add(torch.zeros(2, 1), torch.zeros(2, 1), torch.full((2,), float(i)), torch.zeros(2, 1))
    mem.mark_stage()
    for i in range(10):
        mem.add(
            torch.zeros(2, 1), torch.zeros(2, 1), torch.full((2,), 100.0 + i), torch.zeros(2, 1)
        )
    r = mem.sample(16, old_fraction=0.25).rewards  # (P, B)
    assert ((r < 100).sum(dim=1) == 4).all()  # round(0.25 * 16) old ones, in every learner
    assert set(r[r < 100].tolist()) <= set(map(float, range(30)))
    assert set(r[r >= 100].tolist()) <= {100.0 + i for i in range(10)}
    # without a share: uniform over all 40
    many = mem.sample(4000).rewards
    assert 0.65 < (many < 100).float().mean() < 0.85


@pytest.mark.parametrize("mode", ["keep", "mix"])
def test_kept_replay_survives_the_switch_and_batches_get_the_new_masks(twin_curriculum, mode):
    trainer = DDPGTrainer(twin(twin_curriculum, replay_at_switch=mode))
    trainer.enter_stage(0)
    trainer.run_episode(learn=False)
    n = len(trainer.replay)
    trainer.enter_stage(1)
    assert len(trainer.replay) == n and trainer.replay.new == 0
    if mode == "mix":
        assert trainer.old_fraction == 0.25


# -- 4. progressive critic: earlier columns frozen vs trainable ------------------------------
@pytest.mark.parametrize("frozen", [True, False])
def test_frozen_progressive_critic_keeps_stage_0_column_exactly(twin_curriculum, frozen):
    cfg = twin(twin_curriculum, critic="progressive", critic_freeze_earlier=frozen)
    trainer = DDPGTrainer(cfg)
    trainer.enter_stage(0)
    trainer.run_episode(learn=True)
    net = trainer.agent.learners.critic.net
    before = [w[:, 0].clone() for w in (*net.weights, *net.biases)]
    new_before = [w[:, 1].clone() for w in net.weights]
    lat_before = [lat.clone() for lat in net.laterals]
    trainer.enter_stage(1)
    trainer.run_episode(learn=True)
    col0_same = all(
        torch.equal(b, w[:, 0]) for b, w in zip(before, (*net.weights, *net.biases), strict=True)
    )
    assert col0_same == frozen
    assert not all(torch.equal(b, w[:, 1]) for b, w in zip(new_before, net.weights, strict=True))
    assert any(not torch.equal(b, lat) for b, lat in zip(lat_before, net.laterals, strict=True))


# -- 5. kickstarting (Schmitt et al. 2018) --------------------------------------------------
def test_kickstarting_pulls_learned_actions_back_to_the_switch_policy(twin_curriculum):
    def drift(weight: float) -> float:
        cfg = twin(twin_curriculum, distill_weight=weight, actor_lr=1e-2, distill_decay_episodes=50)
        trainer = DDPGTrainer(cfg)
        trainer.enter_stage(0)
        trainer.run_episode(learn=True)
        trainer.enter_stage(1)
        trainer.schedule(2)
        learners = trainer.agent.learners
        probe = torch.from_numpy(np.random.default_rng(0).normal(size=(2, 64, 6))).float()
        start = learners.act(probe)[..., 0]
        trainer.run_episode(learn=True)
        return float((learners.act(probe)[..., 0] - start).abs().mean())

    assert drift(1000.0) < 0.5 * drift(0.0)


def test_kickstarting_weight_decays_from_the_switch(twin_curriculum):
    trainer = DDPGTrainer(twin(twin_curriculum, distill_weight=2.0, distill_decay_episodes=4))
    trainer.enter_stage(0)
    assert trainer.agent.learners.distill_coef == 0.0
    trainer.enter_stage(1)  # stage 1 starts at episode 2
    assert trainer.agent.learners.distill_coef == pytest.approx(2.0)
    trainer.schedule(6)
    assert trainer.agent.learners.distill_coef == pytest.approx(2.0 * math.exp(-1))


# -- every method together keeps experiments independent (thesis ch. 8) ----------------------
def test_batched_equals_separate_with_every_method_on(twin_curriculum):
    kw = dict(
        noise_sigmas=[[0.3, 0.3], [0.1, 0.3]],
        noise_schedule="exponential",
        teacher="scripted",
        replay_at_switch="mix",
        critic="progressive",
        critic_freeze_earlier=True,
        distill_weight=3.0,
    )
    batched = train(twin(twin_curriculum, experiments=2, seed=5, **kw))
    for e in range(2):
        alone = train(twin(twin_curriculum, experiments=1, seed=5 + e, **kw))
        np.testing.assert_allclose(
            np.array(batched.episode_returns)[:, e],
            np.array(alone.episode_returns)[:, 0],
            rtol=1e-4,
            atol=1e-4,
        )


# -- validation: each bad combination names its field ---------------------------------------
@pytest.mark.parametrize(
    ("fields", "field", "words"),
    [
        ({"noise_sigmas": [[0.3], [0.1, 0.3]]}, "noise_sigmas", "row 0"),
        ({"noise_sigmas": [[0.3, 0.3]]}, "noise_sigmas", "one row per stage"),
        ({"noise_schedule": "linear"}, "noise_schedule", "needs noise_sigmas"),
        ({"replay_old_fraction": 0.5}, "replay_old_fraction", "'mix' only"),
        ({"critic_freeze_earlier": True}, "critic_freeze_earlier", "multi_column"),
        ({"teacher": "scripted", "task": "reacher"}, "teacher", "no scripted teacher"),
        ({"distill_weight": 1.0, "curriculum": None}, "distill_weight", "two stages"),
    ],
)
def test_bad_method_settings_name_the_field(twin_curriculum, fields, field, words):
    data = dict(task="twin_pendulums", curriculum=twin_curriculum, episodes=4)
    data.update(fields)
    if data["task"] == "reacher":
        data["curriculum"] = [
            {"start_episode": 0, "states": ["inner/*"], "actions": ["inner/torque"]},
            {"start_episode": 2, "states": ["*"], "actions": ["*"]},
        ]
    with pytest.raises(ValidationError) as err:
        ExperimentConfig(**data)
    (problem,) = validation_problems(err.value)
    assert problem.loc == (field,)
    assert words in problem.msg


# -- the study statistic --------------------------------------------------------------------
EPISODES = np.array([4, 9, 14, 19])  # evaluations after 5, 10, 15, 20 training episodes
REFERENCE = np.array([[0, 40, 80, 100], [0, 20, 60, 100], [0, 60, 90, 100]], float)
VARIANT = np.array([[50, 90, 95, 100], [10, 70, 90, 95], [0, 20, 40, 70]], float)


def _direct_ratio(ia, ib) -> float:
    """The statistic written out for one resample of seed indices."""
    ref = REFERENCE[list(ib)].mean(axis=0)
    var = VARIANT[list(ia)].mean(axis=0)
    thr = 0.8 * ref[-1]

    def reach(curve):
        hits = [k for k in range(len(curve)) if curve[k] >= thr]
        return EPISODES[hits[0]] + 1 if hits else EPISODES[-1] + 1

    return reach(var) / reach(ref)


def test_episodes_to_threshold_ratio_against_a_direct_computation():
    r = stats.episodes_to_threshold_ratio(VARIANT, EPISODES, REFERENCE, EPISODES)
    # reference mean (0, 40, 76.7, 100): threshold 80 first met at episode 19 -> 20 episodes;
    # variant mean (20, 60, 75, 88.3): at episode 19 as well -> 20; ratio 1
    assert r.threshold == pytest.approx(80.0)
    assert (r.episodes, r.reference_episodes) == (20.0, 20.0)
    assert r.ratio.point == pytest.approx(_direct_ratio(range(3), range(3))) == 1.0
    # the exact bootstrap distribution: all 27 x 27 equally likely resamples of 3 seeds each
    exact = np.array(
        [
            _direct_ratio(ia, ib)
            for ia in itertools.product(range(3), repeat=3)
            for ib in itertools.product(range(3), repeat=3)
        ]
    )
    assert np.quantile(exact, 0.01) <= r.ratio.low <= np.quantile(exact, 0.05)
    assert np.quantile(exact, 0.95) <= r.ratio.high <= np.quantile(exact, 0.99)
    assert not r.censored


def test_a_curve_that_never_reaches_the_threshold_is_censored():
    low = np.full((2, 4), 10.0)
    r = stats.episodes_to_threshold_ratio(low, EPISODES, REFERENCE, EPISODES, censor=40)
    assert r.censored and r.episodes == 40 and r.ratio.point == pytest.approx(40 / 20)
    same = stats.episodes_to_threshold_ratio(REFERENCE, EPISODES, REFERENCE, EPISODES)
    assert same.ratio == stats.Interval(1.0, 1.0, 1.0)


def test_summaries_record_the_ratio_per_variant():
    def curves(x):
        return CurveData(EPISODES, x, x[:, :, None], ["total"], [], True)

    record = {
        "study_id": "s",
        "name": "s",
        "scale": "smoke",
        "definition": {
            "variants": [{"name": "normal"}, {"name": "fast"}, {"name": "flexible"}],
            "claims": [],
        },
        "configs": ["normal", "fast", "flexible"],
        "runs": {},
    }
    data = {"normal": curves(REFERENCE), "fast": curves(VARIANT), "flexible": curves(REFERENCE)}
    summary = summarize_curves(record, data, {})
    by = {v["name"]: v for v in summary["variants"]}
    direct = stats.episodes_to_threshold_ratio(VARIANT, EPISODES, REFERENCE, EPISODES)
    assert by["fast"]["episodes_to_threshold_ratio"]["point"] == direct.ratio.point
    assert by["fast"]["episodes_to_threshold_ratio"]["low"] == direct.ratio.low
    assert by["normal"]["episodes_to_threshold_ratio"]["point"] == 1.0
    assert set(by["fast"]["final_difference"]) == {"normal", "flexible"}
    assert by["fast"]["final_difference"]["normal"]["point"] == pytest.approx(
        VARIANT[:, -1].mean() - REFERENCE[:, -1].mean()
    )


def _record(data: dict) -> dict:
    """A study record naming the variants of ``data``, for ``summarize_curves``."""
    return {
        "study_id": "s",
        "name": "s",
        "scale": "smoke",
        "definition": {"variants": [{"name": n} for n in data], "claims": []},
        "configs": list(data),
        "runs": {},
    }


def test_a_curriculum_reaches_the_threshold_only_in_its_last_stage():
    """Before the switch a flexible run is evaluated on its stage-0 task (the Reacher's
    inner link alone outscores two links' threshold): that is not reaching the whole
    task's return. The summary counts evaluations from the last switch on, and the
    episodes from the run's start."""
    early = np.array([[90, 95, 50, 85], [90, 95, 50, 85]], float)  # high in stage 0
    anywhere = stats.episodes_to_threshold_ratio(early, EPISODES, REFERENCE, EPISODES)
    assert anywhere.episodes == EPISODES[0] + 1
    r = stats.episodes_to_threshold_ratio(
        early, EPISODES, REFERENCE, EPISODES, from_episode=EPISODES[2]
    )
    assert r.episodes == EPISODES[3] + 1 and r.ratio.point == (EPISODES[3] + 1) / 20
    data = {
        "normal": CurveData(EPISODES, REFERENCE, REFERENCE[:, :, None], ["total"], [], True),
        "flexible": CurveData(
            EPISODES, early, early[:, :, None], ["total"], [int(EPISODES[2])], True
        ),
    }
    by = {v["name"]: v for v in summarize_curves(_record(data), data, {})["variants"]}
    assert by["flexible"]["episodes_to_threshold_ratio"]["episodes"] == EPISODES[3] + 1


def test_a_reference_that_did_not_learn_is_flagged_in_the_summary_and_report():
    """TwoCartpoles at medium scale: normal DDPG's curve is flat, at 80% of its final return
    from its first evaluation, so every ratio against it is one evaluation interval."""
    from flexrl_core.studies.report import _ratio_caveat

    flat = np.full((3, 4), 75.0) + np.arange(3)[:, None]

    def summary(reference):
        data = {
            "normal": CurveData(EPISODES, reference, reference[:, :, None], ["total"], [], True),
            "fast": CurveData(EPISODES, VARIANT, VARIANT[:, :, None], ["total"], [], True),
        }
        return summarize_curves(_record(data), data, {})

    learned, flat_summary = summary(REFERENCE), summary(flat)
    assert learned["variants"][0]["episodes_to_threshold_ratio"]["reference_learned"] is True
    assert _ratio_caveat(learned) == ""
    assert flat_summary["variants"][0]["episodes_to_threshold_ratio"]["reference_learned"] is False
    assert "did not learn in this run" in _ratio_caveat(flat_summary)
