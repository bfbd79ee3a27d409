"""What a study is: a named grid of variants (a preset plus overrides) x seeds, the
comparison it makes and the thesis's claims it judges, at one of three scales.

A study is data: :class:`Study` expands, for a scale, into one :class:`ExperimentConfig`
per variant (:func:`expand`); the seeds of a variant are that config's E experiments, so
they train as one batched network (thesis ch. 8), which is the engine's strength. Built-in
studies are in ``builtin.py``; users write their own in TOML (:func:`load_study`).
"""

from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

from pydantic import ValidationError

from flexrl_core.config import ExperimentConfig, config_json, read_toml
from flexrl_core.presets import preset

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

_D = TypeVar("_D", bound="DataclassInstance")

ScaleName = Literal["smoke", "medium", "thesis"]
SCALES: tuple[str, ...] = ("smoke", "medium", "horizon", "thesis")

ClaimKind = Literal[
    "greater",  # variant a ends higher than b (final IQM; CI of the difference of means)
    "similar",  # a ≈ b: the CI of the difference lies within ±margin x the larger mean
    "faster",  # a learns faster than b: the area under the curve is higher
    "learns_after_switch",  # no gain within stage 0, a gain after the switch
    "component_not_learned",  # a reward component stays near zero to the end
    "retained",  # a component after the switch stays above its untrained level
    "drop_and_recover",  # the return drops at the switch and recovers within the run
    "couples_more",  # a's network couples an action to a state group more than b's
    "not_below",  # a ends as high as b: the CI of the difference lies above -margin
    "reaches_sooner",  # a reaches 80% of b's final return in <= margin x b's episodes
]
CLAIM_KINDS: tuple[str, ...] = ClaimKind.__args__  # type: ignore[attr-defined]
_PAIRWISE = ("greater", "similar", "faster", "not_below", "reaches_sooner")  # need a b


class StudyError(ValueError):
    """A study definition that cannot be used; the message names what is wrong."""


@dataclass(frozen=True)
class Variant:
    """One curve of the figure: a preset plus config overrides."""

    name: str
    preset: str
    overrides: dict[str, Any] = field(default_factory=dict)
    label: str = ""  # legend text; the name if empty


@dataclass(frozen=True)
class Sweep:
    """Variants made from ``variant`` by setting ``field`` to each of ``values``.

    ``field`` is a config field (``critic_lr``), a path into it (``curriculum.1.start_episode``)
    or ``switch`` (the start episode of stage 1)."""

    variant: str
    field: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Claim:
    """A statement of the thesis, judged from the CIs (see ``verdicts.py``)."""

    id: str
    text: str  # the thesis's words, with the figure
    kind: str  # one of CLAIM_KINDS
    a: str  # the variant it is about
    b: str = ""  # the variant it compares with (greater, similar, faster)
    component: str = ""  # reward component (component_not_learned, retained)
    margin: float = 0.15  # similar: relative equivalence margin; others: see verdicts.py
    # couples_more: the coupling index's cell (``action`` row, ``group`` column of the
    # task's sub-tasks) of the ``network`` (actor or critic) at the run's last checkpoint
    network: str = ""
    action: str = ""
    group: str = ""


MAX_SWITCH_FACTOR = 1e6  # a factor stretches the switches; past the run's end it is clamped


@dataclass(frozen=True)
class Scale:
    """How a scale changes every variant. ``None`` keeps the preset's value (the thesis's).

    ``switch_factor`` multiplies every stage's start episode (``None`` keeps them); the
    result is clamped into the shortened run. ``note`` says what was cut and why."""

    seeds: int | None = None
    episodes: int | None = None
    episode_steps: int | None = None
    eval_interval: int | None = None
    eval_starts: int | None = None
    switch_factor: float | None = None
    note: str = ""


SMOKE = Scale(
    seeds=2,
    episodes=4,
    episode_steps=25,
    eval_interval=2,
    eval_starts=2,
    switch_factor=0.0,  # clamped to episode 1..: both stages are visited
    note="2 seeds x 4 episodes of 25 steps: a test of the machinery, not a result",
)
THESIS = Scale(note="the thesis's experiment and episode counts (Fig. captions, presets.py)")


@dataclass(frozen=True)
class Study:
    name: str
    title: str
    figure: str  # the thesis figure it reproduces ("Fig. 7")
    comparison: str  # what it compares, one sentence
    variants: tuple[Variant, ...]
    claims: tuple[Claim, ...] = ()
    sweeps: tuple[Sweep, ...] = ()
    scales: dict[str, Scale] = field(default_factory=dict)  # smoke/thesis default above

    def scale(self, name: str) -> Scale:
        if name not in SCALES:
            raise StudyError(f"unknown scale {name!r}; scales are: {', '.join(SCALES)}")
        defaults = {"smoke": SMOKE, "thesis": THESIS}
        if name in self.scales:
            return self.scales[name]
        if name in defaults:
            return defaults[name]
        raise StudyError(f"study {self.name!r} defines no {name!r} scale")

    def all_variants(self) -> list[Variant]:
        """The variants with every sweep expanded (a swept variant is replaced by its
        sweep's members, named ``<variant>-<field>=<value>``)."""
        out: list[Variant] = []
        swept = {s.variant for s in self.sweeps}
        for v in self.variants:
            if v.name not in swept:
                out.append(v)
                continue
            for sweep in (s for s in self.sweeps if s.variant == v.name):
                short = sweep.field.rsplit(".", 1)[-1]
                for value in sweep.values:
                    out.append(
                        Variant(
                            name=f"{v.name}-{short}={value}",
                            preset=v.preset,
                            overrides={**v.overrides, sweep.field: value},
                            label=f"{v.label or v.name}, {short} {value}",
                        )
                    )
        return out

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# -- expansion ----------------------------------------------------------------------------
def _set_path(data: dict[str, Any], path: str, value: Any) -> None:
    """Set ``curriculum.1.start_episode`` style paths in a config dict (``switch`` is
    stage 1's start episode)."""
    if path == "switch":
        path = "curriculum.1.start_episode"
    keys = path.split(".")
    node: Any = data
    for i, key in enumerate(keys[:-1]):
        try:
            node = node[int(key)] if isinstance(node, list) else node[key]
        except (KeyError, IndexError, ValueError, TypeError):
            where = ".".join(keys[: i + 1])
            raise StudyError(f"override {path!r}: the config has no {where!r}") from None
    last = keys[-1]
    if isinstance(node, list):
        try:
            node[int(last)] = value
        except (IndexError, ValueError):
            raise StudyError(f"override {path!r}: no item {last!r}") from None
    elif isinstance(node, dict):
        if path == keys[0] and last not in ExperimentConfig.model_fields:
            raise StudyError(
                f"override {last!r}: unknown config field; fields are: "
                + ", ".join(ExperimentConfig.model_fields)
            )
        node[last] = value
    else:
        raise StudyError(f"override {path!r}: {'.'.join(keys[:-1])!r} is not a table")


def _scale_curriculum(stages: list[dict[str, Any]], factor: float, episodes: int) -> None:
    """Stage starts times ``factor``, kept strictly increasing and inside the run."""
    prev = 0
    for k, st in enumerate(stages):
        if k == 0:
            continue
        start = max(prev + 1, round(st["start_episode"] * factor))
        st["start_episode"] = min(start, episodes - (len(stages) - k))
        prev = st["start_episode"]


def variant_config(study: Study, variant: Variant, scale_name: str) -> ExperimentConfig:
    """The validated config of one variant at one scale; its seeds are its experiments."""
    scale = study.scale(scale_name)
    try:
        data = copy.deepcopy(preset(variant.preset).model_dump())
    except ValueError as exc:
        raise StudyError(f"study {study.name!r}, variant {variant.name!r}: {exc}") from None
    for path, value in variant.overrides.items():
        _set_path(data, path, copy.deepcopy(value))
    plain = {
        "experiments": scale.seeds,
        "episodes": scale.episodes,
        "episode_steps": scale.episode_steps,
        "eval_interval": scale.eval_interval,
        "eval_starts": scale.eval_starts,
    }
    data.update({k: v for k, v in plain.items() if v is not None})
    if scale.switch_factor is not None and data.get("curriculum"):
        _scale_curriculum(data["curriculum"], scale.switch_factor, data["episodes"])
    data["name"] = f"{study.name}/{variant.name}"
    try:
        return ExperimentConfig.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'config'}: {e['msg']}" for e in exc.errors()
        )
        raise StudyError(
            f"study {study.name!r}, variant {variant.name!r} at scale {scale_name}: {problems}"
        ) from None


def expand(study: Study, scale: str) -> dict[str, ExperimentConfig]:
    """Variant name -> config, in the study's order. Raises :class:`StudyError`."""
    variants = study.all_variants()
    names = [v.name for v in variants]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise StudyError(f"study {study.name!r}: variant names repeat: {', '.join(dupes)}")
    configs = {v.name: variant_config(study, v, scale) for v in variants}
    for claim in study.claims:
        for ref in (claim.a, claim.b):
            if ref and ref not in configs:
                raise StudyError(
                    f"study {study.name!r}, claim {claim.id!r}: no variant {ref!r}; "
                    f"variants are: {', '.join(configs)}"
                )
        if claim.kind not in CLAIM_KINDS:
            raise StudyError(
                f"claim {claim.id!r}: unknown kind {claim.kind!r}; kinds: {', '.join(CLAIM_KINDS)}"
            )
        if claim.kind == "couples_more":
            _check_coupling_claim(study, claim, configs)
        if claim.kind in _PAIRWISE and not claim.b:
            raise StudyError(f"claim {claim.id!r}: {claim.kind} compares a with b; no b")
    return configs


def scale_catalog(study: Study) -> dict[str, tuple[dict[str, ExperimentConfig], dict[str, Any]]]:
    """Each scale the study defines -> (its configs, what a catalog shows of it: seeds,
    episodes, steps per episode, experiment-steps of all variants, the scale's note). A
    scale the study does not define is left out. ``flexrl studies`` and the dashboard's
    launch form both list these."""
    from flexrl_core.cost import experiment_steps  # torch: only when a catalog is asked for

    out = {}
    for scale in SCALES:
        try:
            configs = expand(study, scale)
        except StudyError:  # a scale this study does not define
            continue
        first = next(iter(configs.values()))
        out[scale] = (
            configs,
            {
                "seeds": first.experiments,
                "episodes": first.episodes,
                "episode_steps": first.episode_length(),
                "experiment_steps": sum(experiment_steps(c) for c in configs.values()),
                "note": study.scale(scale).note,
            },
        )
    return out


def _check_coupling_claim(study: Study, claim: Claim, configs: dict[str, ExperimentConfig]) -> None:
    """A ``couples_more`` claim names a network, one of the task's actions and sub-tasks."""
    where = f"study {study.name!r}, claim {claim.id!r}"
    if claim.network not in ("actor", "critic") or not claim.b:
        raise StudyError(f"{where}: couples_more needs b and network = 'actor' or 'critic'")
    spec = configs[claim.a].task_spec()
    if claim.action not in spec.action_names:
        raise StudyError(
            f"{where}: no action {claim.action!r}; actions: {', '.join(spec.action_names)}"
        )
    if claim.group not in spec.subtasks:
        groups = ", ".join(spec.subtasks) or "none"
        raise StudyError(f"{where}: no sub-task {claim.group!r}; sub-tasks: {groups}")


def coupling_key(claim: dict[str, Any]) -> str:
    """The name of a ``couples_more`` claim's cell: ``critic:cart2/force<-cart1``."""
    return f"{claim['network']}:{claim['action']}<-{claim['group']}"


def study_id(study: Study, scale: str, configs: dict[str, ExperimentConfig]) -> str:
    """``<name>-<scale>-<hash>``: the same study at the same scale (same configs) has the
    same id, so rerunning the command resumes it; changed configs get a new id. Claims and
    texts are not hashed: they are judged afresh from the runs' data."""
    blob = json.dumps(
        {
            "study": study.name,
            "scale": scale,
            "configs": {k: config_json(c) for k, c in configs.items()},
        },
        sort_keys=True,
    )
    digest = hashlib.sha256(blob.encode()).hexdigest()[:8]
    return f"{study.name}-{scale}-{digest}"


# -- user studies in TOML -----------------------------------------------------------------
_TOP_KEYS = {"name", "title", "figure", "comparison", "variants", "claims", "sweeps", "scales"}


def study_from_dict(data: dict[str, Any], source: str = "study") -> Study:
    """A study from a TOML/JSON mapping; unknown keys and bad types are named."""
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise StudyError(
            f"{source}: unknown key(s) {', '.join(sorted(unknown))}; "
            f"keys are: {', '.join(sorted(_TOP_KEYS))}"
        )
    if not isinstance(data.get("name"), str) or not data["name"]:
        raise StudyError(f"{source}: `name` (a string) is required")
    if not data.get("variants"):
        raise StudyError(f"{source}: at least one [[variants]] table is required")

    def build(cls: type[_D], items: Any, what: str) -> tuple[_D, ...]:
        if not isinstance(items, list):
            raise StudyError(f"{source}: `{what}` must be an array of tables")
        out = []
        fields = set(cls.__dataclass_fields__)
        for i, item in enumerate(items):
            if not isinstance(item, dict):
                raise StudyError(f"{source}: {what}[{i}] must be a table")
            bad = set(item) - fields
            if bad:
                raise StudyError(
                    f"{source}: {what}[{i}]: unknown key(s) {', '.join(sorted(bad))}; "
                    f"keys are: {', '.join(sorted(fields))}"
                )
            try:
                obj = cls(**item)
            except TypeError as exc:
                raise StudyError(f"{source}: {what}[{i}]: {exc}") from None
            out.append(obj)
        return tuple(out)

    variants = build(Variant, data["variants"], "variants")
    sweeps = tuple(
        Sweep(s.variant, s.field, tuple(s.values))
        for s in build(Sweep, data.get("sweeps", []), "sweeps")
    )
    for i, sweep in enumerate(sweeps):
        if not sweep.values:  # it would take its variant away, and the study run nothing
            raise StudyError(f"{source}: sweeps[{i}].values: at least one value is needed")
    claims = build(Claim, data.get("claims", []), "claims")
    scales: dict[str, Scale] = {}
    for name, table in (data.get("scales") or {}).items():
        if name not in SCALES:
            raise StudyError(f"{source}: scales.{name}: unknown scale; scales: {', '.join(SCALES)}")
        (scales[name],) = build(Scale, [table], f"scales.{name}")
        factor = scales[name].switch_factor
        if factor is not None and not (
            isinstance(factor, int | float)
            and not isinstance(factor, bool)
            and 0 <= factor <= MAX_SWITCH_FACTOR
        ):
            raise StudyError(
                f"{source}: scales.{name}.switch_factor: a number in 0..{MAX_SWITCH_FACTOR:g}, "
                f"got {factor!r}"
            )
    for sweep in sweeps:
        if sweep.variant not in {v.name for v in variants}:
            raise StudyError(f"{source}: sweep over {sweep.field!r}: no variant {sweep.variant!r}")
    return Study(
        name=data["name"],
        title=data.get("title", data["name"]),
        figure=data.get("figure", ""),
        comparison=data.get("comparison", ""),
        variants=variants,
        claims=claims,
        sweeps=sweeps,
        scales=scales,
    )


def load_study(path: str | Path) -> Study:
    path = Path(path)
    try:
        data = read_toml(path)
    except ValueError as exc:
        raise StudyError(str(exc)) from None
    return study_from_dict(data, str(path))
