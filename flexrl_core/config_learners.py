"""The fields of each learner that no other learner reads, as a section of their own
(issue 39): ``[td3]`` and ``[sac]`` in a TOML config, ``config.td3`` / ``config.sac`` in
Python, ``--set td3.policy_delay=3`` on the command line.

A section is ``None`` in a config that does not set it, and then means its defaults; a
study's id leaves a ``None`` section out (:func:`flexrl_core.studies.spec.study_id`), so
every committed study keeps its id and every stored run still loads. The fields the
learners share (learning rates, batch size, τ, γ, network sizes) stay where they were;
the presets set them to each paper's values.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class _Section(BaseModel):
    model_config = ConfigDict(
        frozen=True, extra="forbid", allow_inf_nan=False, use_attribute_docstrings=True
    )


class _LearnerSection(_Section):
    decentralized: bool = False
    """True: one independent learner per sub-task, each acting only its own actions and
    learning from its own reward component, as decentralized DDPG does (thesis §3-3,
    Fig. 7; ``algorithm = "decentralized"``), with the critic width of Table 4's
    decentralized critics (``critic_column_hidden``). No curriculum, single critics."""


class TD3Config(_LearnerSection):
    """TD3 (Fujimoto, van Hoof & Meger 2018), its §5 and Table 3."""

    policy_delay: int = Field(2, ge=1, le=1000)
    """Critic updates per actor and target update (d = 2, Fujimoto et al. 2018 §5.2)."""
    target_noise: float = Field(0.2, ge=0, le=10)
    """σ̃ of the target policy smoothing, in normalised actions ([−1, 1]; 0.2, §5.3)."""
    target_noise_clip: float = Field(0.5, ge=0, le=10)
    """The smoothing noise clipped to ±c (c = 0.5, §5.3)."""


class SACConfig(_LearnerSection):
    """SAC with its temperature tuned automatically (Haarnoja et al. 2018, "Soft
    Actor-Critic Algorithms and Applications", §5 and Table 1)."""

    init_alpha: float = Field(1.0, gt=0, le=1e3)
    """α at the start (1.0, as the authors' code and Stable-Baselines3 start it)."""
    alpha_lr: float = Field(3e-4, gt=0, le=1)
    """Adam step size of log α (3e-4, Table 1)."""
    target_entropy_per_action: float = Field(-1.0, ge=-100, le=100)
    """The entropy target per *open* action: the target is this times the number of
    actions the stage controls (−dim(A), Haarnoja et al. 2018 §5), so it changes at each
    switch of the curriculum."""
    learn_alpha: bool = True
    """False: α stays ``init_alpha`` (SAC with a fixed temperature, Haarnoja et al. 2018a)."""
    log_std_min: float = Field(-20.0, ge=-100, le=0)
    """The policy's log σ is clipped to [min, max] (−20, 2: the authors' code)."""
    log_std_max: float = Field(2.0, ge=-10, le=10)


def check_decentralized(config: Any, spec: Any) -> None:
    """Raise if ``config`` (an ``ExperimentConfig``; its ``learner_label`` names it in the
    errors) cannot give each sub-task of ``spec`` (its task's ``TaskSpec``) a learner of
    its own."""
    what = config.learner_label
    if not spec.subtasks:
        raise ValueError(
            f"{what} needs a task whose reward splits into sub-tasks; {config.task!r} has none"
        )
    idle = [
        name
        for name, patterns in spec.subtasks.items()
        if not {n for p in patterns for n in spec.match(p)} & set(spec.action_names)
    ]
    if idle:
        raise ValueError(
            f"{what} gives each sub-task a learner of its own, but {config.task!r}'s sub-task "
            f"{', '.join(map(repr, idle))} owns no action (its sub-tasks are coupled)"
        )
    if config.curriculum is not None:
        raise ValueError(f"{what} takes no curriculum")
    if config.critic != "single":
        raise ValueError(f"{what} uses its own single critics")
