"""One validated config for an experiment: TOML files, CLI flags and HTTP JSON all become it.

Defaults are the thesis's (Appendix B, Table 4, unless a field says otherwise). The model is
frozen: derive a changed copy with :meth:`ExperimentConfig.with_overrides`, never mutate.
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, NamedTuple, Protocol, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from flexrl_core.config_learners import SACConfig, TD3Config, check_decentralized
from flexrl_core.config_sections import SECTION_OF, unread_fields
from flexrl_core.curriculum import Curriculum
from flexrl_core.tasks import task_names, task_spec
from flexrl_core.tasks.base import TaskSpec
from flexrl_core.tasks.teachers import teacher_names

Algorithm = Literal[
    "ddpg",
    "decentralized",
    "monte_carlo",
    "sarsa",
    "sarsa_lambda",
    "q_learning",
    "dqn",
    "mlac",
    "imported",
    "td3",
    "sac",
]
LEARNER_SECTIONS: dict[str, type[BaseModel]] = {"td3": TD3Config, "sac": SACConfig}
"""Each learner's own fields, a section named after it (``[td3]``, ``[sac]``)."""

TABULAR: tuple[str, ...] = ("monte_carlo", "sarsa", "sarsa_lambda", "q_learning")
"""The tabular learners of thesis §2-4-1; they need a discrete task."""
CHAPTER_2: tuple[str, ...] = (*TABULAR, "dqn", "mlac")
"""Chapter 2's learners: none of them takes a curriculum."""


def _leaf_types(annotation: Any) -> set[Any]:
    """The types a field's values are made of: ``list[list[float]] | None`` -> float, None."""
    args = get_args(annotation)
    if get_origin(annotation) is Literal or not args:
        return {annotation}
    return set().union(*(_leaf_types(a) for a in args))


def _holds_a_boolean(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    return isinstance(value, list | tuple) and any(_holds_a_boolean(v) for v in value)


def _no_boolean_numbers(model: type[BaseModel], value: Any, info: ValidationInfo) -> Any:
    """pydantic takes ``true`` for 1 in a number field (``episodes = true`` trained one
    episode): in a field made of numbers only (``episodes``, ``noise_sigmas``' table), a
    boolean is refused. A stage's 0/1 mask may say ``true``/``false``: it means that."""
    if info.field_name is None or not _holds_a_boolean(value):
        return value
    leaves = _leaf_types(model.model_fields[info.field_name].annotation) - {type(None)}
    if leaves and leaves <= {int, float}:
        what = "a number, not a boolean" if isinstance(value, bool) else "numbers, not booleans"
        raise ValueError(f"{what} (got {json.dumps(value)})")
    return value


class StageConfig(BaseModel):
    """One curriculum stage (thesis Tables 2, 3, 6-1 are lists of these)."""

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)

    @field_validator("start_episode", mode="before")
    @classmethod
    def _start_is_a_number(cls, value: Any, info: ValidationInfo) -> Any:
        return _no_boolean_numbers(cls, value, info)

    start_episode: int = Field(0, ge=0)
    """First training episode of the stage; the first stage starts at 0."""
    states: list[str] | list[int] = ["*"]
    """Observed state entries: names / glob patterns (``cart1/*``) or a 0/1 vector in the
    task's observation order."""
    actions: list[str] | list[int] = ["*"]
    """Controlled actions, written the same way."""


class ExperimentConfig(BaseModel):
    """Everything that defines a training run."""

    # The docstring under each field becomes its description in the JSON schema, which the
    # dashboard's form shows: one definition of every field, its default and its source.
    # Upper bounds only keep a number sane (no 10^12-step episodes); whether a run fits the
    # machine is flexrl_core.resources' estimate, checked before a run starts.
    model_config = ConfigDict(
        frozen=True, extra="forbid", allow_inf_nan=False, use_attribute_docstrings=True
    )

    @field_validator("*", mode="before")
    @classmethod
    def _numbers_are_not_booleans(cls, value: Any, info: ValidationInfo) -> Any:
        return _no_boolean_numbers(cls, value, info)

    name: str = ""
    """Free label shown in listings."""
    task: str = "pendulum"
    """A registered task (see ``flexrl_core.tasks.task_names()``)."""
    algorithm: Algorithm = "ddpg"
    """``ddpg``: normal DDPG without a curriculum, flexible DDPG with one (thesis Alg. 3).
    ``decentralized``: one independent DDPG per reward component (thesis §3-3, Fig. 7).
    Chapter 2's learners, without a curriculum: on a discrete task (the maze) the tabular
    ``monte_carlo`` (Alg. 6), ``sarsa`` (eq. 2-22), ``sarsa_lambda`` (Alg. 3) and
    ``q_learning`` (Alg. 4); on a continuous one ``dqn`` (Alg. 7) and ``mlac`` (Alg. 8,
    the (θ, θ̇) pendulum only). MLAC reads ``actor_lr``, ``critic_lr``, ``model_lr``
    as its step sizes α and ``ou_sigma`` as its Gaussian exploration's initial σ.
    ``imported``: a policy trained elsewhere (``flexrl import``), inspected, never trained.
    ``td3`` (Fujimoto et al. 2018) and ``sac`` (Haarnoja et al. 2018): today's learners
    with the thesis's flexible machinery (masks, zero weights from closed entries, the
    multi-column actor, twin critics in any critic form); normal without a curriculum,
    flexible with one; their own fields in the ``td3`` and ``sac`` sections."""
    curriculum: list[StageConfig] | None = Field(None, min_length=1)
    """Stages; ``None`` is normal DDPG (one stage, everything observed and controlled)."""
    critic: Literal["single", "multi_column", "progressive"] = "single"
    """Critic architecture (thesis §4-2; ch. 5 for multi_column; ch. 5/§9 for progressive)."""
    action_columns: list[list[str]] | None = None
    """Actor columns as lists of action names/patterns; default one column per action
    (thesis §4-2, Fig. 3)."""

    experiments: int = Field(1, ge=1, le=256)
    """E experiments (seeds) trained together as one batched network (thesis ch. 8)."""
    episodes: int = Field(100, ge=1, le=1_000_000)
    """Training episodes (warm-up episodes come on top)."""
    episode_steps: int | None = Field(None, ge=1, le=1_000_000)
    """Control steps per episode; ``None`` is the task's own time limit."""
    seed: int = Field(0, ge=0, le=2**32 - 1)
    """Experiment e uses seed ``seed + e``, so a run with E experiments matches E one-
    experiment runs with seeds seed, seed+1, ..."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """``auto`` takes CUDA when present."""

    batch_size: int = Field(64, ge=1, le=65_536)
    """Table 4."""
    actor_lr: float = Field(1e-4, gt=0)
    """Adam learning rate of the actor, Table 4."""
    critic_lr: float = Field(1e-4, gt=0)
    """Adam learning rate of the critic, Table 4."""
    gamma: float = Field(0.99, ge=0, le=1)
    """Discount. Not in Table 4; 0.99 as in the DDPG paper (Lillicrap et al. 2016)."""
    tau: float = Field(0.01, gt=0, le=1)
    """Soft target update rate ("target network tracking rate", Table 4)."""
    buffer_size: int = Field(100_000, ge=1, le=100_000_000)
    """Replay memory capacity per experiment, Table 4."""
    ou_mu: float = 0.0
    """Ornstein–Uhlenbeck mean, Table 4."""
    ou_sigma: float = Field(0.3, ge=0)
    """Ornstein–Uhlenbeck σ, Table 4 (in normalised action units)."""
    ou_theta: float = Field(0.15, ge=0)
    """Ornstein–Uhlenbeck θ, Table 4."""
    warmup_episodes: int = Field(1, ge=0, le=10_000)
    """Episodes at the start of every stage that act (policy + noise) and fill the replay
    memory without training (thesis Alg. 3). The thesis does not give the count; one
    episode (1000 transitions on the MuJoCo tasks) is ours."""
    updates_per_step: int = Field(1, ge=0, le=1_000)
    """Gradient updates per environment step (thesis Alg. 2/3: one)."""

    actor_hidden: int = Field(100, ge=1, le=16_384)
    """Units per hidden layer of each actor column, Table 4."""
    actor_layers: int = Field(3, ge=1, le=64)
    """Hidden layers, Table 4."""
    critic_hidden: int = Field(200, ge=1, le=16_384)
    """Units per hidden layer of the single-column critic, Table 4."""
    critic_column_hidden: int = Field(100, ge=1, le=16_384)
    """Units per layer per column of the multi-column / progressive critic (thesis §5-1),
    and of each decentralized critic (Table 4)."""
    critic_layers: int = Field(3, ge=1, le=64)
    """Hidden layers, Table 4."""
    actor_preact_penalty: float = Field(0.01, ge=0)
    """λ of a penalty λ·mean(z²) on the actor's pre-tanh outputs z, added to the actor's
    loss (not in the thesis). Without it, Adam drives |z| far past the tanh's range and the
    policy locks into constant, saturated actions (issue 10)."""
    leaky_slope: float = Field(0.01, ge=0, lt=1)
    """Negative slope of the leaky ReLU; 0.01 is Lasagne's default, the thesis's library."""

    # -- chapter 2's learners (Part II, Examples 2.1-2.6, Tables A-1..A-6) -----------------
    epsilon: float = Field(1.0, ge=0, le=1)
    """Initial exploration probability of the ε-greedy learners (tabular, DQN). The thesis
    does not give it; 1 (explore only) is ours."""
    exploration_decay: float = Field(1.0, gt=0, le=1)
    """Factor on the exploration after every training episode: on ε (tabular, DQN), on the
    noise's σ (DDPG). Tables A-1..A-6 (their "ϵ"); 1 keeps it constant, as Table 4 does."""
    alpha: float = Field(0.2, gt=0, le=1)
    """Step size of the tabular TD learners, Tables A-2, A-3. Monte Carlo control averages
    its returns (1/N, Alg. 6) instead."""
    trace_lambda: float = Field(0.7, ge=0, le=1)
    """λ of SARSA(λ)'s accumulating eligibility traces, Table A-3."""
    target_update_steps: int = Field(0, ge=0, le=1_000_000)
    """0: soft target updates with ``tau`` (Table 4). N > 0: the target networks are hard
    copies of the learned ones, renewed every N updates (Table A-4: 10, Table A-6: 100)."""
    discrete_actions: int = Field(3, ge=2, le=1_024)
    """DQN on a continuous-action task: torques evenly spaced over the action bounds. The
    thesis does not give the count; its Fig. 2-17 colours three (clockwise, none,
    counterclockwise)."""
    rbf_per_dim: int = Field(12, ge=2, le=64)
    """MLAC: normalised radial basis functions per dimension, Table A-5."""
    rbf_width: float = Field(4 / 11, gt=0)
    """MLAC: width W of the radial basis functions, Table A-5 (in the state scaled to
    [−1, 1]; ``flexrl_core.agents.mlac``)."""
    model_lr: float = Field(0.1, gt=0)
    """MLAC: step size of the process model, Table A-5."""
    eval_policy: Literal["greedy", "behaviour"] = "greedy"
    """``greedy``: evaluate the deterministic policy (thesis Figs. 7, 8). ``behaviour``:
    the ε-greedy policy at the current ε (MLAC: its Gaussian σ), as the captions of
    Figs. 2-8..2-21 say ("the stochastic policy is evaluated"); chapter 2's learners only
    (DDPG evaluates its deterministic policy)."""

    eval_interval: int = Field(10, ge=1, le=1_000_000)
    """Evaluate every this many episodes (thesis Fig. 7 and 8 captions)."""
    eval_starts: int = Field(10, ge=1, le=100_000)
    """Randomised start states per evaluation (thesis Fig. 7 and 8 captions)."""
    torch_threads: int | None = Field(None, ge=1, le=1_024)
    """Cap on torch's intra-op threads while training; ``None`` leaves torch's default."""
    precision: Literal["fp32", "bf16"] = "fp32"
    """Matmul precision of the DDPG updates. ``bf16``: forward and backward matmuls in
    bfloat16 (faster on CPUs with AVX-512 BF16 or AMX, and on GPUs), with float32 weights,
    gradients, Adam moments and losses; acting and evaluation stay float32. Not in the
    thesis, which trained in float32. It learns as fp32 does (30 seeds of cartpole
    swing-up, docs/benchmarks/precision.json) but is not the default where the CPU has it:
    a study must resume on whichever machine comes next (README, Precision)."""

    # -- beyond the thesis (issue 15: its recommendations, Part I §9 and ch. 11) ----------
    # Every default below is the thesis's flexible DDPG exactly; ``methods.py`` says how
    # each option works and ``_check_methods`` rejects combinations that would not act.
    noise_sigmas: list[list[float]] | None = None
    """OU σ per stage (rows) and per action group (columns; an action's group is the stage
    that opens it), e.g. ``[[0.3, 0.3], [0.1, 0.3]]`` lowers the stage-0 actions' σ after
    the switch (thesis §9, ch. 11: "lower the exploration noise on the previously learned
    action"). ``None``: ``ou_sigma`` for every action in every stage (Table 4)."""
    noise_schedule: Literal["constant", "linear", "exponential"] = "constant"
    """How a group's σ moves from its value in the previous stage (``ou_sigma`` in stage 0)
    to its ``noise_sigmas`` entry: at once, linearly over ``noise_decay_episodes``, or
    exponentially with that time constant. Not in the thesis."""
    noise_decay_episodes: int = Field(20, ge=1, le=1_000_000)
    """Episodes of the linear schedule / time constant of the exponential one."""
    teacher: Literal["zero", "scripted"] = "zero"
    """What drives the actions a stage does not control yet. ``zero``: nothing (thesis
    Alg. 3, masked actions are 0). ``scripted``: the task's scripted controller
    (``tasks/teachers.py``), so the states those actions affect get visited (thesis §9,
    ch. 11 "teacher" for uncontrollable actions). Not in the thesis's experiments."""
    replay_at_switch: Literal["clear", "keep", "mix"] = "clear"
    """``clear``: the replay memory is emptied at every stage switch (thesis §4-2).
    ``keep``: transitions are stored unmasked and kept; the current stage's masks are
    applied when a batch is drawn. ``mix``: kept as well, but each minibatch takes a fixed
    share ``replay_old_fraction`` from earlier stages' transitions. Not in the thesis
    (its conclusion, ch. 10, blames the clearing for part of the drop at the switch)."""
    replay_old_fraction: float | None = Field(None, ge=0, le=1)
    """``mix`` only: share of each minibatch drawn from earlier stages (default 0.25)."""
    critic_freeze_earlier: bool = False
    """Multi-column / progressive critic: from stage k on, the columns of groups < k (and
    the laterals into them) are frozen, as Rusu et al. 2016 freeze earlier columns; only
    the new column and its laterals from earlier columns learn. ``False``: every column
    keeps training (the thesis does not ask for freezing)."""
    distill_weight: float = Field(0.0, ge=0, le=1_000)
    """Kickstarting (Schmitt et al. 2018, arXiv:1803.03835): after a switch, λ·mean
    (π(s) − π_prev(s))² over the actions of earlier stages joins the actor's loss, π_prev
    the actor frozen at the switch; λ decays as ``distill_weight``·exp(−t /
    ``distill_decay_episodes``). 0: off (the thesis)."""
    distill_decay_episodes: int = Field(20, ge=1, le=1_000_000)
    """Time constant (episodes after the switch) of the kickstarting weight's decay."""

    td3: TD3Config | None = None
    """TD3's own fields (``[td3]`` in TOML, ``--set td3.policy_delay=3``); ``None``: the
    paper's defaults. Read by algorithm ``td3`` only."""
    sac: SACConfig | None = None
    """SAC's own fields (``[sac]``); ``None``: the paper's defaults. Read by ``sac`` only."""

    @model_validator(mode="after")
    def _check_against_task(self) -> ExperimentConfig:
        if self.task not in task_names():
            raise ValueError(f"unknown task {self.task!r}; known tasks: {', '.join(task_names())}")
        spec = self.task_spec()
        curriculum = self.build_curriculum()  # raises with the stage and entry named
        last = curriculum.stages[-1].start_episode
        if last >= self.episodes:
            raise ValueError(
                f"curriculum stage {curriculum.num_stages - 1} starts at episode {last} but "
                f"the run has only {self.episodes} episodes"
            )
        if self.algorithm == "imported":
            if spec.discrete:
                raise ValueError(f"an imported policy needs a continuous task, not {self.task!r}")
            if self.curriculum is not None:
                raise ValueError("an imported policy has no curriculum (one stage: everything)")
        elif (self.algorithm in TABULAR) != spec.discrete:
            kind = "a discrete" if spec.discrete else "a continuous"
            raise ValueError(
                f"algorithm {self.algorithm!r} does not learn {kind} task such as "
                f"{self.task!r}; "
                + (
                    "use one of " + ", ".join(TABULAR)
                    if spec.discrete
                    else "the tabular learners need the maze"
                )
            )
        if self.algorithm in CHAPTER_2 and self.curriculum is not None:
            raise ValueError(f"algorithm {self.algorithm!r} takes no curriculum")
        if self.eval_policy == "behaviour" and self.algorithm not in CHAPTER_2:
            raise ValueError(
                f"eval_policy 'behaviour' is for chapter 2's learners ({', '.join(CHAPTER_2)}); "
                f"algorithm {self.algorithm!r} evaluates its deterministic policy (greedy)"
            )
        if self.is_decentralized:
            check_decentralized(self, spec)
        self.build_action_columns()
        self._check_methods(curriculum)
        defaults = type(self).model_fields
        changed = {
            f
            for f in SECTION_OF
            if getattr(self, f) != defaults[f].get_default(call_default_factory=True)
        }
        problems = unread_fields(self.algorithm, changed)
        for section in LEARNER_SECTIONS:
            if getattr(self, section) is not None and self.algorithm != section:
                problems.append(
                    f"{section}: a section of algorithm {section!r}; algorithm "
                    f"{self.algorithm!r} does not read it"
                )
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def _check_methods(self, curriculum: Curriculum) -> None:
        """Issue 15's options: each error names the field and what it needs."""
        n = curriculum.num_stages
        if self.noise_sigmas is not None:
            if len(self.noise_sigmas) != n:
                raise ValueError(
                    f"noise_sigmas: needs one row per stage ({n}), got {len(self.noise_sigmas)}"
                )
            for k, row in enumerate(self.noise_sigmas):
                if len(row) != n:
                    raise ValueError(
                        f"noise_sigmas: row {k} needs one σ per action group ({n}: the group "
                        f"of an action is the stage that opens it), got {len(row)}"
                    )
                if any(not (0.0 <= x < float("inf")) for x in row):
                    raise ValueError(f"noise_sigmas: row {k} must hold finite σ >= 0, got {row}")
        elif self.noise_schedule != "constant":
            raise ValueError(
                f"noise_schedule: {self.noise_schedule!r} needs noise_sigmas (the σ to move to)"
            )
        staged = {
            "teacher": self.teacher != "zero",
            "replay_at_switch": self.replay_at_switch != "clear",
            "critic_freeze_earlier": self.critic_freeze_earlier,
            "distill_weight": self.distill_weight > 0,
        }
        for name, used in staged.items():
            if not used:
                continue
            allowed = ("ddpg",) if name == "critic_freeze_earlier" else ("ddpg", "td3", "sac")
            if self.algorithm not in allowed:
                raise ValueError(f"{name}: works with algorithm {' or '.join(allowed)} only")
            if n < 2:
                raise ValueError(f"{name}: needs a curriculum of at least two stages")
        if self.replay_old_fraction is not None and self.replay_at_switch != "mix":
            raise ValueError(
                "replay_old_fraction: applies to replay_at_switch = 'mix' only, "
                f"not {self.replay_at_switch!r}"
            )
        if self.critic_freeze_earlier and self.critic == "single":
            raise ValueError(
                "critic_freeze_earlier: needs critic 'multi_column' or 'progressive' (a "
                "single critic has no earlier columns)"
            )
        if self.teacher == "scripted" and self.task not in teacher_names():
            known = ", ".join(teacher_names()) or "none"
            raise ValueError(
                f"teacher: task {self.task!r} has no scripted teacher; tasks with one: {known}"
            )

    @property
    def is_decentralized(self) -> bool:
        """One learner per sub-task: ``algorithm = "decentralized"`` (DDPG, thesis §3-3),
        or TD3 or SAC with ``decentralized = true`` in their section."""
        section = getattr(self, self.algorithm) if self.algorithm in LEARNER_SECTIONS else None
        return self.algorithm == "decentralized" or bool(section and section.decentralized)

    @property
    def learner_label(self) -> str:
        """How errors name the learner: ``algorithm 'ddpg'``, ``decentralized TD3
        (td3.decentralized)``."""
        if self.is_decentralized and self.algorithm in LEARNER_SECTIONS:
            return f"decentralized {self.algorithm.upper()} ({self.algorithm}.decentralized)"
        return f"algorithm {self.algorithm!r}"

    def task_spec(self) -> TaskSpec:
        return task_spec(self.task)

    def build_curriculum(self) -> Curriculum:
        spec = self.task_spec()
        if self.curriculum is None:
            return Curriculum.full(spec)
        return Curriculum(spec, [s.model_dump() for s in self.curriculum])

    def build_action_columns(self) -> list[list[int]]:
        """Actor columns as lists of action indices; every action in exactly one column."""
        spec = self.task_spec()
        if self.action_columns is None:
            return [[a] for a in range(spec.n_actions)]
        columns: list[list[int]] = []
        seen: dict[int, int] = {}
        for c, patterns in enumerate(self.action_columns):
            names = {n for p in patterns for n in spec.match(p)}
            idx = [i for i, n in enumerate(spec.action_names) if n in names]
            if not idx:
                raise ValueError(
                    f"action_columns[{c}]: {patterns} match no action of {spec.name!r}"
                )
            for i in idx:
                if i in seen:
                    raise ValueError(
                        f"action_columns: {spec.action_names[i]!r} is in columns {seen[i]} and {c}"
                    )
                seen[i] = c
            columns.append(idx)
        missing = [spec.action_names[i] for i in range(spec.n_actions) if i not in seen]
        if missing:
            raise ValueError(f"action_columns: no column for {', '.join(missing)}")
        return columns

    def episode_length(self) -> int:
        return self.episode_steps or self.task_spec().episode_steps

    def with_overrides(self, **updates: Any) -> ExperimentConfig:
        """A validated copy with some fields replaced; a learner's section given as a
        dict is merged into the one the config has (``td3={"policy_delay": 3}`` keeps the
        section's other fields)."""
        data = self.model_dump()
        for name in LEARNER_SECTIONS:
            given, own = updates.get(name), data.get(name)
            if isinstance(given, dict) and isinstance(own, dict):
                updates = {**updates, name: {**own, **given}}
        return ExperimentConfig.model_validate({**data, **updates})


def config_json(config: ExperimentConfig) -> dict[str, Any]:
    """The config as JSON for an id: a learner section left at ``None`` is left out, so
    every id hashed before the sections existed (issue 39) stays what it was."""
    data = config.model_dump(mode="json")
    for name in LEARNER_SECTIONS:
        if data.get(name) is None:
            data.pop(name, None)
    return data


def config_to_toml(config: ExperimentConfig) -> str:
    """The config as a TOML file ``flexrl train --config`` reads back (fields left at
    ``None`` are omitted: TOML has no null, and ``None`` is their default)."""

    def literal(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(literal(x) for x in v) + "]"
        raise TypeError(f"cannot write {v!r} as TOML")

    data = config.model_dump()
    stages = data.pop("curriculum")
    sections = {k: data.pop(k) for k in LEARNER_SECTIONS}
    lines = [f"{k} = {literal(v)}" for k, v in data.items() if v is not None]
    for name, section in sections.items():
        if section is not None:
            lines += ["", f"[{name}]"] + [f"{k} = {literal(v)}" for k, v in section.items()]
    for stage in stages or []:
        lines += ["", "[[curriculum]]"] + [f"{k} = {literal(v)}" for k, v in stage.items()]
    return "\n".join(lines) + "\n"


def parse_config(data: dict[str, Any]) -> ExperimentConfig:
    """Validate a plain mapping (TOML table, JSON body) into an :class:`ExperimentConfig`."""
    return ExperimentConfig.model_validate(data)


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file's tables; ``ValueError`` naming the file and what is wrong: unreadable,
    not UTF-8 text, or not valid TOML (its line and column)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        where = f"{exc.reason} at byte {exc.start}"
        raise ValueError(f"{path}: not UTF-8 text, as TOML is ({where})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None


def load_config(path: str | Path) -> ExperimentConfig:
    """Read and validate a TOML config file."""
    return parse_config(read_toml(path))


class Problem(NamedTuple):
    """One validation problem, located at the field it is about."""

    loc: tuple[str | int, ...]  # e.g. ("curriculum", 1, "states"); () for the whole config
    msg: str
    type: str
    input: Any = None


_FIELDS = frozenset(ExperimentConfig.model_fields)

# Fields added after runs were first stored whose defaults do exactly what those runs did:
# chapter 2's learners (issue 14; used only by their own algorithms, or 1.0 / 0 / "greedy",
# which leave DDPG as it was) and issue 15's methods (all off by default). A stored config
# that lacks only these describes the same experiment as today's with their defaults:
# ``flexrl_core.studies.runner.finished_twin`` reuses such runs. Checked: fig8's flexible
# config trained by the code before issue 15 and by today's gives bit-identical actions
# across a switch. ``actor_preact_penalty`` (0.01) is not here: runs stored before it
# existed trained without the penalty. Reuse trusts that the training code did not change
# what a config means; after such a change, ``flexrl study --no-reuse``.
NEUTRAL_WHEN_ABSENT = frozenset(
    {
        "alpha",
        "critic_freeze_earlier",
        "discrete_actions",
        "distill_decay_episodes",
        "distill_weight",
        "epsilon",
        "eval_policy",
        "exploration_decay",
        "model_lr",
        "noise_decay_episodes",
        "noise_schedule",
        "noise_sigmas",
        "rbf_per_dim",
        "rbf_width",
        "replay_at_switch",
        "replay_old_fraction",
        "target_update_steps",
        "teacher",
        "trace_lambda",
        "precision",  # fp32, what every run did before bf16 was an option
    }
)
assert NEUTRAL_WHEN_ABSENT <= _FIELDS
_STAGE = re.compile(r"^curriculum stage (\d+)")


class _HasErrors(Protocol):
    def errors(self) -> Sequence[Any]: ...


def validation_problems(exc: _HasErrors, prefix: tuple[str | int, ...] = ()) -> list[Problem]:
    """The problems of a failed validation (pydantic's ``ValidationError``, or FastAPI's
    ``RequestValidationError`` of a body holding a config), each at its field (under
    ``prefix``).

    The config's own checks (unknown task, a stage starting after the last episode, ...)
    raise with an empty location but begin their message with what they are about; their
    location is derived from that, so every problem names a field. The CLI prints these,
    the API returns them as FastAPI-style ``{loc, msg, type}``."""
    out = []
    for err in exc.errors():
        loc = (*prefix, *err.get("loc", ()))
        msg = str(err.get("msg", "")).removeprefix("Value error, ")
        if not loc or loc[-1] in ("body", "config", "overrides"):
            loc = (*loc, *_located(msg))
        out.append(Problem(loc, msg, str(err.get("type", "value_error")), err.get("input")))
    return out


def _located(msg: str) -> tuple[str | int, ...]:
    if m := _STAGE.match(msg):
        return ("curriculum", int(m.group(1)))
    if msg.startswith("unknown task"):
        return ("task",)
    word = re.split(r"[\s:\[.']", msg, maxsplit=1)[0]
    if word in _FIELDS:
        return (word,)
    if msg.startswith("algorithm "):
        return ("algorithm",)
    return ()
