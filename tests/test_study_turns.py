"""A study trained in turns (``flexrl study --chunk N``) equals one trained variant after
variant, to the last bit: the turns are exact resumes (issue 24)."""

from test_studies import tiny_study

from flexrl_core.config import ExperimentConfig
from flexrl_core.store import RunStore
from flexrl_core.studies import load_study, run_study
from flexrl_core.studies.runner import StopAfter


def stored(data, run_id):
    with RunStore(data) as store:
        return [
            (m.kind, m.episode, m.experiment, m.value, m.std, m.components, m.critic_loss)
            for m in store.metrics(run_id)
        ]


def test_a_study_in_turns_equals_one_trained_in_one_go(tmp_path):
    study = load_study(tiny_study(tmp_path, episodes=5, steps=20))
    whole = run_study(study, "medium", tmp_path / "whole", torch_threads=1)
    lines: list[str] = []
    turns = run_study(
        study, "medium", tmp_path / "turns", torch_threads=1, chunk=2, log=lines.append
    )
    assert whole.status == turns.status == "finished"
    # in turns: 2 + 2 + 1 episodes per variant, alternating between the variants
    order = [line.split("training ")[1].split(" ")[0] for line in lines if "training" in line]
    assert order == ["base-critic_lr=0.001", "base-critic_lr=0.0003"] * 3
    for variant, run_id in whole.runs.items():
        assert stored(tmp_path / "turns", turns.runs[variant]) == stored(tmp_path / "whole", run_id)
        with RunStore(tmp_path / "turns") as store:
            resumed = [e for e in store.events_after(turns.runs[variant]) if e.kind == "resumed"]
        assert len(resumed) == 2 and all(e.data["exact"] for e in resumed)


def test_stop_after_counts_from_the_resumed_episode():
    from flexrl_core.events import EpisodeEnd, RunStarted

    stop = StopAfter(5)
    stop.seen(RunStarted(experiments=1, episodes=9, stages=[0], start_episode=3))
    assert not stop.is_set()
    stop.seen(EpisodeEnd(episode=4, stage=0, returns=[0.0], components=[[0.0]], critic_loss=[0.0]))
    assert stop.is_set()


def test_a_summary_states_what_the_study_cost(tmp_path):
    from flexrl_core.cost import experiment_steps

    study = load_study(tiny_study(tmp_path, episodes=3, steps=20))
    outcome = run_study(study, "medium", tmp_path, torch_threads=1)
    cost = outcome.summary["cost"]
    # 2 variants x 2 seeds x (3 episodes + 1 warm-up) x 20 steps
    configs = [ExperimentConfig.model_validate(c) for c in _record(outcome)["configs"].values()]
    assert cost["experiment_steps"] == sum(experiment_steps(c) for c in configs) == 2 * 2 * 4 * 20
    assert cost["flops"] > 0 and cost["cpu_s"] > 0 and cost["wall_s"] > 0
    assert 0 < cost["share_of_sgemm"] < 1.5 and cost["sgemm_gflops"] > 1
    assert cost["cpu"]


def _record(outcome):
    import json

    return json.loads((outcome.folder / "study.json").read_text())


def test_matmul_flops_are_counted_exactly_on_a_known_network():
    import torch

    from flexrl_core.cost import count_matmul_flops

    x, w = torch.randn(4, 8, 16, requires_grad=True), torch.randn(4, 16, 32, requires_grad=True)
    forward = 2 * 4 * 8 * 16 * 32
    assert count_matmul_flops(lambda: torch.bmm(x, w)) == forward
    # the backward of a bmm is two bmms of the same size
    assert count_matmul_flops(lambda: torch.bmm(x, w).sum().backward()) == 3 * forward


def test_td3_and_sac_steps_are_counted_with_their_twin_critics():
    """A study's time estimate counts TD3's and SAC's matmuls (they counted as 0 before):
    with DDPG's networks, a twin critic costs more per step; TD3's actor moves every
    ``policy_delay`` updates, so its step is the mean over one such cycle."""
    from flexrl_core.cost import step_flops
    from flexrl_core.presets import preset

    small = dict(experiments=2, episode_steps=20)
    ddpg, td3, sac = (
        step_flops(preset(f"two-cartpoles-{name}").with_overrides(**small))
        for name in ("ddpg", "td3", "sac")
    )
    assert 0 < ddpg < td3 < sac
    lazy = preset("two-cartpoles-td3").with_overrides(td3={"policy_delay": 4}, **small)
    assert step_flops(lazy) < td3  # the actor updated half as often
