"""The task contract: named entries, reward components, many instances stepped together.

Every task domain lives in one file of this package (dm_control's ``suite/cartpole.py`` is
the model) and registers itself with :func:`register`. A task object steps ``num_instances``
independent copies of its MDP together, because the trainer runs E experiments (and E x 10
evaluation starts) in lockstep (thesis ch. 8). Randomness is always passed in: each instance
draws its start state from its own ``numpy.random.Generator``, so the same seed gives the
same trajectory whatever else runs beside it.

Episodes end by their time limit (``spec.episode_steps``), a truncation that the learner
bootstraps through. A task with a true terminal state (the quadcopter's crash) says which
instances have reached one in :meth:`Task.terminated`; those stand absorbing until the next
reset, so that all instances keep stepping in lockstep.
"""

from __future__ import annotations

import abc
import difflib
import fnmatch
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np


@dataclass(frozen=True)
class TaskSpec:
    """What a task offers, known without building any physics."""

    name: str
    description: str
    observation_names: tuple[str, ...]
    action_names: tuple[str, ...]
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    reward_components: tuple[str, ...]
    """Named parts of the reward; they sum to the reward (weights already applied)."""
    episode_steps: int
    control_timestep: float
    observation_low: tuple[float, ...] | None = None
    """Bounds of each observation entry (``None`` means unbounded)."""
    observation_high: tuple[float, ...] | None = None
    subtasks: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    """Reward component -> glob patterns over entry names that belong to it: the coupling
    index's state groups. Decentralized DDPG (thesis §3-3) gives each such sub-task its own
    agent, where every sub-task owns an action; empty for tasks whose reward does not split
    into parts."""
    reward_range: tuple[float, float] = (0.0, 1.0)
    """Bounds of the per-step reward."""
    uses_mujoco: bool = True
    units: Mapping[str, str] = field(default_factory=dict)
    """Unit of every entry (observations and actions) by name; '' is dimensionless.
    Actions in [-1, 1] that a motor scales by its gear are 'normalised'."""
    angles: Mapping[str, tuple[str, str]] = field(default_factory=dict)
    """Angles observed as a cosine and a sine: angle name -> (cos entry, sin entry). The
    pair is one quantity, so an inspector sets both from one angle (an entry of its own
    for surfaces and sliders, in rad); the names are not observation entries."""
    action_scales: Mapping[str, tuple[float, str]] | None = field(default=None, repr=False)
    """Action -> (task units per unit of the network's output, unit), where the spec
    knows it without building the task (dm_control's suite, from its catalog); ``None``:
    read from the task's model (``inspection.action_scales``)."""
    instance_bytes: int | None = None
    """Memory of one instance (model and data), where known: what memory admission counts
    for a task whose instances are larger than a cartpole's (a humanoid). ``None``: the
    estimate for every MuJoCo task (``resources.MUJOCO_INSTANCE_BYTES``)."""
    drawing_xml: str | None = field(default=None, repr=False)
    """For a task without a MuJoCo model: an MJCF drawing whose joints take the task's
    ``qpos``, so the 3D viewer can replay it. ``None`` for MuJoCo tasks (they replay their
    own stage's model, ``Task.model_xml``)."""
    discrete: bool = False
    """Observations and actions are integers within their bounds: a tabular task (the
    maze), for the tabular learners (``flexrl_core.agents.tabular``) and only them."""
    action_labels: tuple[str, ...] = ()
    """For a discrete task: the name of each value of its one action (``left``, ...)."""
    evaluation_kwargs: Mapping[str, Any] = field(default_factory=dict)
    """``make_task`` keyword arguments of the evaluation tasks, where the thesis evaluates
    from other starts than it trains from (the maze's blue square, the pendulum at rest)."""

    @property
    def n_observations(self) -> int:
        return len(self.observation_names)

    @property
    def n_actions(self) -> int:
        return len(self.action_names)

    def entry_names(self) -> tuple[str, ...]:
        """Observation names followed by action names: the columns of a curriculum table."""
        return self.observation_names + self.action_names

    def angle_of(self, name: str) -> str | None:
        """The declared angle whose cosine or sine ``name`` is, or ``None``."""
        return next((a for a, pair in self.angles.items() if name in pair), None)

    def match(self, pattern: str) -> list[str]:
        """Entry names (observations and actions) matching a name or glob pattern."""
        return [n for n in self.entry_names() if fnmatch.fnmatchcase(n, pattern)]


class StepResult(NamedTuple):
    observation: np.ndarray  # (N, S) float64
    reward: np.ndarray  # (N,)
    components: np.ndarray  # (N, C); sums over C to ``reward``


class Task(abc.ABC):
    """``num_instances`` copies of one MDP, stepped together.

    Subclasses accept ``num_instances`` and ``spec`` (passed on to this ``__init__`` by the
    registry) and implement ``reset``, ``step`` and
    ``qpos``. Actions arrive already masked and inside ``spec.action_low/high``.
    """

    spec: TaskSpec

    def __init__(self, num_instances: int = 1, spec: TaskSpec | None = None) -> None:
        if num_instances < 1:
            raise ValueError(f"num_instances must be >= 1, got {num_instances}")
        self.num_instances = num_instances
        if spec is not None:  # a registered variant (e.g. the sparse TwoCartpoles) has its own
            self.spec = spec

    def set_stage(self, stage: int, state_mask: np.ndarray, action_mask: np.ndarray) -> None:  # noqa: B027
        """Curriculum hook, called before the episodes of each stage (and before evaluation).

        Tasks whose MDP changes with the curriculum (the flexible Reacher, thesis §5 Fig. 6)
        rebuild themselves here; the others ignore it.
        """

    @abc.abstractmethod
    def reset(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """Start a new episode in every instance; instance i draws from ``rngs[i]``.

        Returns the observations, shape (N, S)."""

    @abc.abstractmethod
    def step(self, actions: np.ndarray) -> StepResult:
        """Apply actions of shape (N, A) for one control step."""

    @abc.abstractmethod
    def qpos(self) -> np.ndarray:
        """Generalised positions of every instance, (N, nq): replayed with ``mj_forward``."""

    def terminated(self) -> np.ndarray | None:
        """(N,) bool: instances whose episode reached a true terminal state (a crash) and
        stand absorbing until the next ``reset`` (no motion, reward 0). The learner must not
        bootstrap from a terminal state. ``None`` for tasks that end only by their time
        limit (a truncation, bootstrapped through)."""
        return None

    def model_xml(self) -> str | None:
        """MJCF of the current stage's model (``None`` for tasks without MuJoCo)."""
        return None

    def _check_rngs(self, rngs: Sequence[np.random.Generator]) -> None:
        if len(rngs) != self.num_instances:
            raise ValueError(
                f"{self.spec.name}: reset needs one generator per instance "
                f"({self.num_instances}), got {len(rngs)}"
            )


_REGISTRY: dict[str, Callable[..., Task]] = {}
_SPECS: dict[str, TaskSpec] = {}


def register(name: str, spec: TaskSpec, **fixed_kwargs: Any) -> Callable[[type[Task]], type[Task]]:
    """Class decorator: register a task class (or a variant of it via ``fixed_kwargs``)."""

    def decorator(cls: type[Task]) -> type[Task]:
        if name in _REGISTRY:
            raise ValueError(f"task {name!r} registered twice")

        def factory(num_instances: int = 1, **kwargs: Any) -> Task:
            return cls(num_instances=num_instances, spec=spec, **{**fixed_kwargs, **kwargs})

        _REGISTRY[name] = factory
        _SPECS[name] = spec
        return cls

    return decorator


_LAZY: dict[str, Callable[[], TaskSpec]] = {}  # name -> its spec, built on first use
_PREFIXES: dict[str, int] = {}  # a family's name prefix (``dmc/``) -> how many tasks


def register_lazy(
    name: str, spec: Callable[[], TaskSpec], cls: type[Task], prefix: str = ""
) -> None:
    """Register a task whose spec is built only when first asked for (a family of many
    tasks, as dm_control's suite, lists without building each)."""
    if name in _REGISTRY:
        raise ValueError(f"task {name!r} registered twice")

    def factory(num_instances: int = 1, **kwargs: Any) -> Task:
        return cls(num_instances=num_instances, spec=task_spec(name), **kwargs)

    _REGISTRY[name] = factory
    _LAZY[name] = spec
    if prefix:
        _PREFIXES[prefix] = _PREFIXES.get(prefix, 0) + 1


_RESOLVERS: dict[str, tuple[str, Callable[[str], None]]] = {}  # prefix -> (what, register)


def register_resolver(prefix: str, what: str, resolve: Callable[[str], None]) -> None:
    """Names under ``prefix`` that are registered when first asked for (an open family, as
    Gymnasium's ids: ``gym/<id>``). ``resolve(name)`` registers the task or raises a
    ``ValueError`` that says why it cannot be one; ``what`` describes the family."""
    _RESOLVERS[prefix] = (what, resolve)


def _resolve(name: str) -> None:
    for prefix, (_, resolve) in _RESOLVERS.items():
        if name.startswith(prefix) and name not in _REGISTRY:
            resolve(name)


def task_names() -> list[str]:
    return sorted(_REGISTRY)


def builtin_task_names() -> list[str]:
    """The tasks outside a family (``dmc/...``, and ``gym/...`` once named)."""
    families = (*_PREFIXES, *_RESOLVERS)
    return [n for n in task_names() if not n.startswith(families)]


def unknown_task_message(name: str) -> str:
    """What an unknown name is told: the known tasks, and each family by its prefix."""
    close = difflib.get_close_matches(name, task_names(), n=3)
    hint = f" Did you mean {', '.join(close)}?" if close else ""
    families = "".join(
        f"; {p}<domain>-<task>: {n} tasks (`flexrl tasks`)" for p, n in _PREFIXES.items()
    ) + "".join(f"; {p}<id>: {what}" for p, (what, _) in _RESOLVERS.items())
    return f"unknown task {name!r}.{hint} Known tasks: {', '.join(builtin_task_names())}{families}"


def task_spec(name: str) -> TaskSpec:
    """The spec of a registered task, without building it."""
    spec = _SPECS.get(name)
    if spec is not None:
        return spec
    _resolve(name)  # gym/<id>: registered now, or a ValueError that says why not
    if name in _SPECS:
        return _SPECS[name]
    if name in _LAZY:
        spec = _SPECS[name] = _LAZY[name]()
        return spec
    raise ValueError(unknown_task_message(name))


def make_task(name: str, num_instances: int = 1, **kwargs: Any) -> Task:
    """Build ``num_instances`` copies of a registered task."""
    task_spec(name)  # clear error for unknown names
    return _REGISTRY[name](num_instances=num_instances, **kwargs)
