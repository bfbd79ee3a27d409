"""Which algorithms read which fields of :class:`~flexrl_core.config.ExperimentConfig`
(issue 23): the config's sections.

The config stays one flat model, and TOML files stay flat, on purpose: a stored run's
config and a study's id are its JSON, so nesting the fields would change the id of every
study and make every stored run's config unreadable, and a flat ``flexrl train --set
alpha=0.1`` reads better than a section path. The sections live here instead, as data: the
launch form shows a section's fields only for the algorithms that read them, and a config
that sets a field its algorithm never reads is refused, naming the section and who reads
it (``batch_size = 32`` for a tabular learner is a mistake, not a setting).

A field not listed belongs to every algorithm (the task, episodes, seeds, evaluation,
γ, the learning rates and σ that DDPG and MLAC share...).
"""

from __future__ import annotations

from typing import NamedTuple

DDPG = ("ddpg", "decentralized")
MODERN = ("td3", "sac")  # issue 39: the thesis's machinery on today's learners
TABULAR = ("monte_carlo", "sarsa", "sarsa_lambda", "q_learning")


class Section(NamedTuple):
    name: str
    algorithms: tuple[str, ...]  # the algorithms that read these fields
    fields: tuple[str, ...]
    what: str


SECTIONS: tuple[Section, ...] = (
    Section(
        "ou-noise",
        (*DDPG, "td3"),
        ("ou_mu", "ou_theta"),
        "Ornstein-Uhlenbeck exploration (DDPG; TD3's Gaussian is OU with θ = 1); SAC "
        "explores by its own stochastic policy",
    ),
    Section(
        "ddpg",
        (*DDPG, *MODERN),
        (
            "warmup_episodes",
            "actor_hidden",
            "actor_layers",
            "critic_column_hidden",
            "actor_preact_penalty",
            "precision",
            "action_columns",
        ),
        "flexible, normal and decentralized DDPG (thesis Table 4), TD3 and SAC",
    ),
    Section(
        "beyond",
        ("ddpg", *MODERN),
        (
            "teacher",
            "replay_at_switch",
            "replay_old_fraction",
            "distill_weight",
            "distill_decay_episodes",
        ),
        "the thesis's recommendations for flexible learners (Part I §9, issue 15)",
    ),
    Section(
        "beyond-noise",
        ("ddpg", "td3"),
        ("noise_sigmas", "noise_schedule", "noise_decay_episodes"),
        "σ per stage and action group, for learners with OU noise (issue 15)",
    ),
    Section(
        "beyond-critic",
        ("ddpg",),
        ("critic_freeze_earlier",),
        "earlier critic columns frozen (issue 15; one critic, not TD3's or SAC's twins)",
    ),
    Section(
        "replay",
        (*DDPG, *MODERN, "dqn"),
        (
            "batch_size",
            "buffer_size",
            "tau",
            "updates_per_step",
            "critic_hidden",
            "critic_layers",
            "leaky_slope",
            "target_update_steps",
        ),
        "learners with a replay memory and a critic network (DDPG, TD3, SAC, DQN)",
    ),
    Section("epsilon-greedy", (*TABULAR, "dqn"), ("epsilon",), "ε-greedy exploration"),
    # Monte Carlo control averages its returns (1/N, thesis Alg. 6): no step size
    Section(
        "tabular",
        ("sarsa", "sarsa_lambda", "q_learning"),
        ("alpha",),
        "the tabular TD learners (Tables A-2, A-3)",
    ),
    Section("traces", ("sarsa_lambda", "mlac"), ("trace_lambda",), "eligibility traces"),
    Section("dqn", ("dqn",), ("discrete_actions",), "DQN (Table A-4)"),
    Section("mlac", ("mlac",), ("rbf_per_dim", "rbf_width", "model_lr"), "MLAC (Table A-5)"),
)

SECTION_OF: dict[str, Section] = {f: s for s in SECTIONS for f in s.fields}


def fields_for(algorithm: str) -> set[str]:
    """The sectioned fields that ``algorithm`` reads."""
    return {f for s in SECTIONS if algorithm in s.algorithms for f in s.fields}


def unread_fields(algorithm: str, changed: set[str]) -> list[str]:
    """Errors for the fields in ``changed`` (set away from their defaults) that
    ``algorithm`` never reads, each naming the field, its section and who reads it."""
    out = []
    for name in sorted(changed):
        section = SECTION_OF.get(name)
        if section is None or algorithm in section.algorithms:
            continue
        out.append(
            f"{name}: a field of section {section.name!r} ({section.what}; read by "
            f"{', '.join(section.algorithms)}); algorithm {algorithm!r} does not read it"
        )
    return out
