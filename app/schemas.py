"""The HTTP API's records: request bodies and responses, each defined once (STYLE 7).

Configs are :class:`ExperimentConfig` itself and task descriptions are the library's
:class:`TaskSpec`, never re-declared; the page reads field names, defaults and
descriptions from these (and from ``/api/config/schema``), not from its own copies.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Annotated, Any, Literal, get_type_hints

from pydantic import BaseModel, ConfigDict, Field, create_model, model_validator

from flexrl_core.config import ExperimentConfig
from flexrl_core.events import event_kinds
from flexrl_core.inspection import Surface
from flexrl_core.presets import presets
from flexrl_core.store import CheckpointRecord, RunRecord, RunStatus
from flexrl_core.tasks.base import TaskSpec

# Fixed-length arrays in responses are lists with a length, not tuples: a tuple becomes
# JSON Schema's prefixItems, which schemathesis cannot follow in a response it validates
# (tests/test_fuzz_api.py reached these routes once the coupling routes gave it links).
Pair = Annotated[list[float], Field(min_length=2, max_length=2)]

JobState = Literal["queued", "running"]


def model_from(
    record: type,
    name: str,
    *,
    exclude: tuple[str, ...] = (),
    override: Mapping[str, Any] | None = None,
    **extra: Any,
) -> type[BaseModel]:
    """A response model with the fields of a library record (a NamedTuple or a
    dataclass), derived, not copied: a field added to the record appears in the API.
    ``override`` replaces a field's annotation (arrays become lists); ``extra`` adds
    fields, as ``create_model``."""
    hints = get_type_hints(record)
    names = (
        [f.name for f in dataclasses.fields(record)]
        if dataclasses.is_dataclass(record)
        else list(record._fields)  # type: ignore[attr-defined]
    )
    fields: dict[str, Any] = {
        n: ((override or {}).get(n, hints[n]), ...) for n in names if n not in exclude
    }
    unknown = set(override or {}) - set(fields)
    if unknown:
        raise TypeError(f"{name}: {record.__name__} has no field(s) {sorted(unknown)}")
    return create_model(name, **fields, **extra)


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    running: int = Field(description="jobs training in this server now")
    queued: int = Field(description="jobs waiting for a free slot")
    max_jobs: int
    viewer: bool = Field(description="whether the 3D viewer runs")
    auth_required: bool
    data_dir: str


# -- tasks, presets, configs --------------------------------------------------------------
class StageMask(BaseModel):
    states: list[int]
    actions: list[int]


TaskSpecOut = model_from(
    TaskSpec,
    "TaskSpecOut",
    override={
        # JSON has no infinity: an unbounded entry's bound is null
        "observation_low": Annotated[
            list[float | None] | None, Field(description="null where unbounded")
        ],
        "observation_high": Annotated[
            list[float | None] | None, Field(description="null where unbounded")
        ],
    },
)


def task_spec_out(spec: TaskSpec) -> BaseModel:
    def finite(bounds: tuple[float, ...] | None) -> list[float | None] | None:
        return None if bounds is None else [b if math.isfinite(b) else None for b in bounds]

    data = {f.name: getattr(spec, f.name) for f in dataclasses.fields(spec)}
    data["observation_low"] = finite(spec.observation_low)
    data["observation_high"] = finite(spec.observation_high)
    return TaskSpecOut(**data)


class TaskOut(BaseModel):
    spec: TaskSpecOut  # type: ignore[valid-type]
    entry_ranges: dict[str, tuple[float, float]] = Field(
        description="default axis/slider range of every state and action entry"
    )
    units: dict[str, str] = Field(
        description="unit of every entry ('' for dimensionless), from the task's spec"
    )
    action_scales: dict[str, tuple[float, str]] = Field(
        default_factory=dict,
        description="action -> [task units per unit of the network's output, unit]: a MuJoCo "
        "motor's gear ('normalised' actions), else [1, the action's unit]",
    )
    subtask_masks: dict[str, StageMask] = Field(
        description="per sub-task (reward component), the 0/1 entries that belong to it"
    )


class StageRow(BaseModel):
    """One row of the thesis's curriculum tables (Tables 2, 3, 6-1): 0/1 per named state
    and action, in the task's order, and the episode the stage starts."""

    start_episode: int
    states: list[int]
    actions: list[int]


class PresetOut(BaseModel):
    name: str
    description: str
    config: ExperimentConfig
    stages: list[StageRow]


class RunAnnotate(BaseModel):
    """A run's tags and note (issue 41 §3); a field left out is left as it is."""

    model_config = ConfigDict(extra="forbid")

    tags: list[Annotated[str, Field(pattern=r"^[A-Za-z0-9_.:/+-]{1,40}$")]] | None = Field(
        None, max_length=20, description="labels: letters, digits and -_.:/+, at most 20"
    )
    note: str | None = Field(None, max_length=10_000, description="free text")


class RunCreate(BaseModel):
    """A new run: a preset (with optional field overrides) or a full config."""

    # The rule of _one_source, in the schema too, so that clients (and fuzzers) know it
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "oneOf": [
                {
                    "required": ["preset"],
                    "properties": {"preset": {"type": "string"}, "config": {"type": "null"}},
                },
                {
                    "required": ["config"],
                    "properties": {
                        "config": {"type": "object"},
                        "preset": {"type": "null"},
                        "overrides": {"type": "object", "maxProperties": 0},
                    },
                },
            ]
        },
    )

    preset: str | None = Field(
        None,
        max_length=100,
        description="a name from /api/presets",
        json_schema_extra={"enum": [*presets(), None]},
    )
    config: ExperimentConfig | None = None
    overrides: dict[str, Any] = Field(
        default_factory=dict, description="ExperimentConfig fields replacing the preset's"
    )
    name: str | None = Field(None, max_length=200, description="label shown in listings")

    @model_validator(mode="after")
    def _one_source(self) -> RunCreate:
        if (self.preset is None) == (self.config is None):
            raise ValueError("give exactly one of `preset` and `config`")
        if self.config is not None and self.overrides:
            raise ValueError("`overrides` go with `preset`; put the fields into `config`")
        return self


# -- runs ---------------------------------------------------------------------------------
class Progress(BaseModel):
    episodes_done: int
    episodes: int
    fraction: float
    stage: int = Field(description="curriculum stage of the next episode (0-based)")
    stages: int
    stage_starts: list[int]
    eta_s: float | None = Field(description="seconds left at the current pace (running runs)")


class EvaluationOut(BaseModel):
    """The newest evaluation (store's summary): mean over experiments, std pooled over
    every experiment and start."""

    episode: int
    stage: int
    mean: float | None = Field(description="null when an experiment diverged (NaN)")
    std: float | None
    returns: list[float | None]


# The store's record of a run, as it is (times in unix seconds), with its config validated
RunRecordOut = model_from(
    RunRecord, "RunRecordOut", override={"status": RunStatus, "config": ExperimentConfig}
)


class RunOut(RunRecordOut):  # type: ignore[valid-type, misc]
    stages: list[StageRow]
    progress: Progress
    job: JobState | None = Field(description="queued or running in this server's job manager")
    resumable: bool = Field(
        description="interrupted, cancelled or stranded queued, not training here, and not "
        "a study's or a search's (resumed through its study)"
    )
    latest_evaluation: EvaluationOut | None
    source: dict[str, Any] | None = Field(
        None,
        description="an imported run's source: its file, format, SHA-256, library and "
        "networks (the PolicyImported event)",
    )


class JobAction(BaseModel):
    run: RunOut
    action: Literal["queued", "stopping", "dequeued"]


# -- metrics ------------------------------------------------------------------------------
class Stats(BaseModel):
    """Across experiments at one point (population std); None where no value is finite."""

    mean: float | None
    std: float | None
    min: float | None
    max: float | None


class CurvePoint(BaseModel):
    """One point of a learning curve: an evaluation (thesis Fig. 7/8: mean over
    ``eval_starts`` deterministic starts per experiment) or one training episode."""

    episode: int
    stage: int
    n: int = Field(description="experiments with a finite value")
    value: Stats = Field(description="return, across experiments")
    components: list[Stats] = Field(description="per reward component, in the task's order")
    per_experiment: list[float | None]
    critic_loss: Stats | None = None
    created_at: float | None = Field(
        None,
        description="unix seconds the point was recorded (the curves' wall-time axis; a "
        "resumed run's later episodes carry their new time)",
    )
    preact_abs: Stats | None = Field(
        None,
        description="train: the actor's mean |pre-tanh| on the episode's states, across "
        "experiments (issue 10: a saturated tanh locks the policy into constant actions)",
    )
    saturated: Stats | None = Field(
        None, description="train: the fraction of actions with |tanh z| > 0.99, across experiments"
    )
    q_ratio: Stats | None = Field(
        None,
        description="eval: the critic's mean Q(s, π(s)) over the mean discounted return on "
        "the evaluation's own episodes (1: calibrated, > 1: overestimates), across experiments "
        "(issue 21 §2; none where episodes are shorter than the discount horizon)",
    )
    q_pearson: Stats | None = Field(
        None, description="eval: the Pearson r of that Q and return, across experiments"
    )


class MetricsOut(BaseModel):
    run_id: str
    kind: Literal["eval", "train"]
    reward_components: list[str]
    experiments: int
    stage_starts: list[int]
    last_seq: int = Field(description="stream from here (Last-Event-ID) for what follows")
    points: list[CurvePoint]


class StreamMessage(BaseModel):
    """The data of one Server-Sent Event; its SSE ``id`` is ``seq``."""

    seq: int
    kind: str = Field(description="one of: " + ", ".join(event_kinds().values()))
    created_at: float
    data: dict[str, Any]
    point: CurvePoint | None = Field(None, description="episode/evaluation events, aggregated")
    status: RunStatus | None = None


class EventKindsOut(BaseModel):
    kinds: dict[str, str] = Field(
        description="event class of flexrl_core.events -> its kind (the SSE event name)"
    )
    end: str = Field(description="the stream's closing event")


# -- checkpoints and inspection -----------------------------------------------------------
CheckpointOut = model_from(
    CheckpointRecord,
    "CheckpointOut",
    exclude=("run_id", "path"),  # in the URL already; a server-side path
    override={"episode": Annotated[int, Field(description="last trained episode (0-based)")]},
    label=(str, Field(description="how the viewer and the page name it")),
)
"""A stored checkpoint: :class:`flexrl_core.store.CheckpointRecord`'s fields, and a label."""


class RolloutOut(BaseModel):
    """One deterministic evaluation episode of one experiment (thesis Figs. 4-1 to 4-8)."""

    run_id: str
    checkpoint: str
    episode: int
    stage: int
    experiment: int
    seed: int
    task: str
    observation_names: list[str]
    action_names: list[str]
    reward_components: list[str]
    control_timestep: float
    time: list[float] = Field(description="seconds at every state, (T + 1,)")
    states: list[list[float]] = Field(description="(T + 1, S) unmasked observations")
    actions: list[list[float]] = Field(description="(T, A) in task units")
    rewards: list[float]
    components: list[list[float]] = Field(description="(T, C)")
    total_return: float
    component_returns: list[float]


class SurfaceRequest(BaseModel):
    """Actor or critic over two entries, every other entry at a fixed value (thesis §9-1,
    Figs. 5-1, 5-4)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    kind: Literal["actor", "critic"] = "actor"
    experiment: int = Field(0, ge=0)
    x: str = Field(max_length=100, description="state entry (critic: or action) on the x axis")
    y: str = Field(max_length=100)
    action: str | None = Field(
        None, max_length=100, description="actor: the action shown (default: the first)"
    )
    held_actions: list[str] | None = Field(
        None,
        max_length=64,
        description="critic: actions held at fixed_actions; null is Q(s, π(s))",
    )
    fixed: dict[str, float] = Field(
        default_factory=dict, description="every other state entry (default 0)"
    )
    fixed_actions: dict[str, float] = Field(default_factory=dict)
    grid: int = Field(41, ge=2, le=101)
    x_range: tuple[float, float] | None = None
    y_range: tuple[float, float] | None = None
    reference: str | None = Field(
        None,
        pattern=r"^[A-Za-z0-9_.-]{1,64}$",
        description="a second checkpoint of the same run (tag or episode): z is then this "
        "checkpoint's surface minus the reference's, on the same grid and fixed entries "
        "(issue 13 item 7: what changed at the switch, e.g. latest − stage-0-end)",
    )
    reference_run: str | None = Field(
        None,
        pattern=r"^[A-Za-z0-9_-]{1,64}$",
        description="the reference's run, another run on the same task (issue 41 §4: "
        "flexible minus normal DDPG's final policy); default this run",
    )


SurfaceOut = model_from(
    Surface,
    "SurfaceOut",
    override={
        "x_values": list[float],
        "y_values": list[float],
        "z": Annotated[
            list[list[float | None]],
            Field(
                description="(ny, nx): z[j][i] at (x_values[i], y_values[j]); null where not finite"
            ),
        ],
        "unobserved": Annotated[
            list[str], Field(description="axis entries masked in this stage (z is flat)")
        ],
    },
    run_id=(str, ...),
    checkpoint=(str, ...),
    z_bounds=(
        tuple[float | None, float | None],
        Field(description="actor: the action's bounds; critic: r/(1-γ) bounds (thesis §9-1)"),
    ),
    ms=(float, Field(description="server time to compute, milliseconds")),
    z_scale=(
        float,
        Field(
            1.0,
            description="actor: task units per unit of z (a MuJoCo motor's gear; 1 where the "
            "action is in task units already); z × z_scale is in z_unit",
        ),
    ),
    z_unit=(str, Field("", description="actor: the unit of z × z_scale (N, N·m); critic: ''")),
    reference=(
        str | None,
        Field(None, description="the reference checkpoint's tag: z is the difference"),
    ),
    reference_stage=(int | None, Field(None, description="the reference checkpoint's stage")),
    reference_run=(
        str | None,
        Field(None, description="the reference's run, where it is another run's checkpoint"),
    ),
)
"""A surface: :class:`flexrl_core.inspection.Surface`'s fields (arrays as nested lists),
with the run and checkpoint it was computed from."""


class RangesOut(BaseModel):
    """Slider / axis ranges from a checkpoint's own rollouts (issue 13 item 4)."""

    run_id: str
    checkpoint: str
    experiment: int
    seeds: list[int] = Field(description="the rollouts' start seeds")
    steps: int = Field(description="states the ranges were taken from")
    ranges: dict[str, Pair] = Field(
        description="every state entry, declared angle and action: [low, high]"
    )


class ViewerOut(BaseModel):
    url: str | None = Field(description="the running 3D viewer, or null when disabled")


class ErrorOut(BaseModel):
    detail: str | list[dict[str, Any]]


class CouplingOut(BaseModel):
    """A checkpoint's coupling index (issue 21 §1; thesis Figs. 5-1, 5-4, ch. 7)."""

    run_id: str
    checkpoint: str
    experiment: int
    stage: int
    network: Literal["actor", "critic"]
    group_by: Literal["curriculum", "subtasks", "entries"]
    weighting: Literal["raw", "spread"]
    groups: list[str] = Field(description="column names: a curriculum stage, sub-task or entry")
    members: list[list[str]] = Field(description="the state entries of each column")
    action_names: list[str]
    index: list[list[float]] = Field(
        description="(A, G) mean |derivative| of each action over each group's states, each "
        "open action's row divided by its sum (a closed action's row is 0)"
    )
    raw: list[list[float]] = Field(description="(A, G) before the row normalisation")
    open_actions: list[bool] = Field(description="the checkpoint's stage controls the action")
    states: int = Field(description="visited states averaged over")
    seeds: list[int] = Field(description="start seeds of the rollouts the states come from")
    method: str = Field(description="the derivative used")
    ms: float = Field(description="server time to compute, milliseconds")


class CalibrationOut(BaseModel):
    """Q(s, π(s)) against the discounted Monte-Carlo return (issue 21 §2)."""

    run_id: str
    checkpoint: str
    experiment: int
    stage: int
    gamma: float
    tail: Literal["drop", "bootstrap"] = Field(
        description="drop: only states with at least `horizon` steps left (γ^horizon ≤ "
        "tail_tol); bootstrap: every state, the truncated tail filled with γ^(T−t) Q(s_T, π(s_T))"
    )
    horizon: int
    tail_tol: float
    states: int = Field(description="states compared")
    pearson: float | None = Field(
        description="correlation of Q and G; null where either is constant"
    )
    mean_q: float | None
    mean_return: float | None
    ratio: float | None = Field(description="mean Q / mean G (null where mean G is 0)")
    bias: float | None = Field(description="mean(Q − G): > 0 overestimates")
    rmse: float | None
    seeds: list[int] = Field(description="start seeds of the rollouts")
    steps: int = Field(description="steps per rollout (the time limit T)")
    value: str = Field(
        "Q",
        description="what Q is: Q, min(Q1, Q2) for TD3's and SAC's twin critics, V for an "
        "imported state-value network",
    )
    points: list[Annotated[list[float], Field(min_length=4, max_length=4)]] = Field(
        description="a fixed sample of [start index, t, Q, G] for a scatter plot"
    )
    note: str | None = Field(None, description="why there is nothing to compare, if so")
    ms: float = Field(description="server time to compute, milliseconds")
