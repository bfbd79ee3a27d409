"""What a curriculum search is: a flexible-DDPG preset, a space of curriculum schedules
declared with Ray Tune's distributions, a scale, and the held-out comparison that judges
the schedule the search found (issue 22).

A search is a TOML file of its own, marked ``kind = "search"`` (a study file has no
``kind``; ``flexrl study`` rejects the key, ``flexrl search`` requires it)::

    kind = "search"
    name = "reacher-switch"
    preset = "reacher-flexible-50"      # the curriculum whose schedule is searched
    normal = "reacher-ddpg"             # held-out reference: normal DDPG
    flexible = "reacher-flexible-50"    # held-out: the thesis's flexible DDPG
    trials = 8                          # at most this many trials (the budget may stop sooner)
    objective = "auc"                   # "auc" (default) or "last"

    [space]                             # Tune distributions; randint is inclusive here
    switch = {randint = [5, 50]}        # stage 1's start episode (a list: one per stage)
    noise = {choice = ["none", [[0.3, 0.3], [0.1, 0.3]]]}   # noise_sigmas per stage
    replay_at_switch = {choice = ["clear", "keep", "mix"]}
    distill_weight = {uniform = [0.0, 5.0]}                  # kickstarting's weight

    [asha]                              # optional; see ``trial.py`` for the defaults
    grace_period = 20
    reduction_factor = 2

    [scales.smoke]                      # seeds per trial, held-out seeds, run length
    seeds = 2
    heldout_seeds = 3
    episodes = 60
    episode_steps = 50

Every field a distribution names is an :class:`ExperimentConfig` field (or ``switch``,
``noise``, ``kickstart``); a bad distribution, an unknown field or a switch range outside
the run's episodes raises :class:`SearchError` naming the field, before anything runs.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flexrl_core.config import ExperimentConfig, read_toml
from flexrl_core.presets import preset
from flexrl_core.studies.spec import (
    SCALES,
    Claim,
    Scale,
    Study,
    StudyError,
    Variant,
    expand,
    variant_config,
)


class SearchError(ValueError):
    """A search definition that cannot be used; the message names the field."""


DISTRIBUTIONS = ("randint", "uniform", "loguniform", "choice")
"""Tune's sampling functions a ``[space]`` entry may name (``{randint = [lo, hi]}``...)."""
ALIASES = {"noise": "noise_sigmas", "kickstart": "distill_weight"}
OBJECTIVES = ("auc", "last")
SEED_STRIDE = 100_000  # --seed N: trial and held-out seeds start at N x this


@dataclass(frozen=True)
class Dist:
    """One searched parameter: a Tune distribution over the values of one config field."""

    name: str  # as written in [space] (``switch`` or ``switch.2`` for a later stage)
    kind: str  # one of DISTRIBUTIONS
    args: tuple[Any, ...]

    def domain(self) -> Any:
        """The Tune sample domain (``randint``'s upper end made inclusive)."""
        from ray import tune

        if self.kind == "randint":
            return tune.randint(int(self.args[0]), int(self.args[1]) + 1)
        if self.kind == "uniform":
            return tune.uniform(float(self.args[0]), float(self.args[1]))
        if self.kind == "loguniform":
            return tune.loguniform(float(self.args[0]), float(self.args[1]))
        return tune.choice(list(self.args))

    def corners(self) -> list[Any]:
        """The values that bound what it can draw (validated before the search runs)."""
        if self.kind == "choice":
            return list(self.args)
        return [self.args[0], self.args[1]]

    def path(self) -> str:
        """The config path it sets (``switch.K`` is stage K's start episode)."""
        if self.name == "switch":
            return "curriculum.1.start_episode"
        if self.name.startswith("switch."):
            return f"curriculum.{self.name.split('.', 1)[1]}.start_episode"
        return ALIASES.get(self.name, self.name)


@dataclass(frozen=True)
class SearchScale:
    """How long each trial and held-out run is. ``None`` keeps the preset's value."""

    seeds: int | None = None  # experiments per trial
    heldout_seeds: int | None = None  # experiments per held-out variant (default: seeds)
    episodes: int | None = None
    episode_steps: int | None = None
    eval_interval: int | None = None
    eval_starts: int | None = None
    trials: int | None = None  # overrides the search's `trials` at this scale
    flexible_switch: int | None = None  # the thesis's flexible DDPG's switch (default: its own)
    overrides: dict[str, Any] = field(default_factory=dict)  # every run at this scale
    note: str = ""

    def study_scale(self, seeds: int | None) -> Scale:
        return Scale(
            seeds=seeds,
            episodes=self.episodes,
            episode_steps=self.episode_steps,
            eval_interval=self.eval_interval,
            eval_starts=self.eval_starts,
            note=self.note,
        )


@dataclass(frozen=True)
class Search:
    name: str
    preset: str
    normal: str
    flexible: str
    space: tuple[Dist, ...]
    title: str = ""
    trials: int = 8
    objective: str = "auc"
    overrides: dict[str, Any] = field(default_factory=dict)
    asha: dict[str, Any] = field(default_factory=dict)
    scales: dict[str, SearchScale] = field(default_factory=dict)

    def scale(self, name: str) -> SearchScale:
        if name in self.scales:
            return self.scales[name]
        if name == "thesis":
            return SearchScale(note="the presets' own experiment and episode counts")
        known = ", ".join([*self.scales, "thesis"])
        raise SearchError(f"search {self.name!r} defines no scale {name!r}; its scales: {known}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# -- parsing ------------------------------------------------------------------------------
_TOP = {"kind", "name", "title", "preset", "normal", "flexible", "trials", "objective",
        "overrides", "space", "asha", "scales"}  # fmt: skip
_ASHA = {"grace_period", "reduction_factor"}


def _dist(name: str, spec: Any, source: str) -> Dist:
    where = f"{source}: space.{name}"
    if not isinstance(spec, dict) or len(spec) != 1:
        raise SearchError(
            f"{where}: must be one Tune distribution, e.g. {{randint = [5, 50]}}; "
            f"distributions: {', '.join(DISTRIBUTIONS)}"
        )
    ((kind, args),) = spec.items()
    if kind not in DISTRIBUTIONS:
        raise SearchError(
            f"{where}: unknown distribution {kind!r}; distributions: {', '.join(DISTRIBUTIONS)}"
        )
    if not isinstance(args, list) or not args:
        raise SearchError(f"{where}: {kind} needs a list of values")
    if kind == "choice":
        return Dist(name, kind, tuple(args))
    if len(args) != 2 or not all(isinstance(a, (int, float)) for a in args):
        raise SearchError(f"{where}: {kind} needs [low, high], got {args!r}")
    lo, hi = args
    if kind == "randint" and not all(isinstance(a, int) for a in args):
        raise SearchError(f"{where}: randint needs integer bounds, got {args!r}")
    if not lo < hi:
        raise SearchError(f"{where}: {kind} needs low < high, got {args!r}")
    if kind == "loguniform" and lo <= 0:
        raise SearchError(f"{where}: loguniform needs low > 0, got {args!r}")
    return Dist(name, kind, (lo, hi))


def search_from_dict(data: dict[str, Any], source: str = "search") -> Search:
    """A search from a TOML mapping; every problem names its key."""
    if data.get("kind") != "search":
        raise SearchError(f'{source}: a search file starts with kind = "search"')
    unknown = set(data) - _TOP
    if unknown:
        raise SearchError(
            f"{source}: unknown key(s) {', '.join(sorted(unknown))}; "
            f"keys: {', '.join(sorted(_TOP))}"
        )
    for key in ("name", "preset", "normal"):
        if not isinstance(data.get(key), str) or not data[key]:
            raise SearchError(f"{source}: `{key}` (a string) is required")
    space_data = data.get("space")
    if not isinstance(space_data, dict) or not space_data:
        raise SearchError(f"{source}: a [space] table with at least one distribution is required")
    space: list[Dist] = []
    for name, spec in space_data.items():
        if name == "switch" and isinstance(spec, list):  # one distribution per later stage
            space += [_dist(f"switch.{k + 1}", s, source) for k, s in enumerate(spec)]
        else:
            space.append(_dist(name, spec, source))
    fields = set(ExperimentConfig.model_fields)
    for d in space:
        if not d.name.startswith("switch") and d.path() not in fields:
            raise SearchError(
                f"{source}: space.{d.name}: not a config field; searchable: switch, noise, "
                "kickstart or any of " + ", ".join(sorted(fields))
            )
    switches = [d for d in space if d.name.startswith("switch")]
    for a, b in itertools.pairwise(switches):
        if max(a.corners()) >= min(b.corners()):
            raise SearchError(
                f"{source}: space.{b.name}: its range must lie after space.{a.name}'s (stages "
                "start in order)"
            )
    trials = data.get("trials", 8)
    if not isinstance(trials, int) or trials < 1:
        raise SearchError(f"{source}: `trials` must be an integer >= 1, got {trials!r}")
    objective = data.get("objective", "auc")
    if objective not in OBJECTIVES:
        raise SearchError(f"{source}: `objective` must be one of {', '.join(OBJECTIVES)}")
    asha = data.get("asha", {})
    if not isinstance(asha, dict) or set(asha) - _ASHA:
        raise SearchError(f"{source}: [asha] takes only {', '.join(sorted(_ASHA))}")
    scales: dict[str, SearchScale] = {}
    known = set(SearchScale.__dataclass_fields__)
    for name, table in (data.get("scales") or {}).items():
        if name not in SCALES:
            raise SearchError(
                f"{source}: scales.{name}: unknown scale; scales: {', '.join(SCALES)}"
            )
        bad = set(table) - known if isinstance(table, dict) else {"(not a table)"}
        if bad:
            raise SearchError(
                f"{source}: scales.{name}: unknown key(s) {', '.join(sorted(bad))}; "
                f"keys: {', '.join(sorted(known))}"
            )
        scales[name] = SearchScale(**table)
    return Search(
        name=data["name"],
        title=data.get("title", data["name"]),
        preset=data["preset"],
        normal=data["normal"],
        flexible=data.get("flexible", data["preset"]),
        space=tuple(space),
        trials=trials,
        objective=objective,
        overrides=dict(data.get("overrides", {})),
        asha=dict(asha),
        scales=scales,
    )


def load_search(path: str | Path) -> Search:
    path = Path(path)
    try:
        data = read_toml(path)
    except ValueError as exc:
        raise SearchError(str(exc)) from None
    return search_from_dict(data, str(path))


# -- expansion: trials, seeds, the held-out study -----------------------------------------
def overrides_of(search: Search, params: dict[str, Any]) -> dict[str, Any]:
    """Config overrides of one point of the space (``noise = "none"``: no noise table)."""
    by_name = {d.name: d for d in search.space}
    out: dict[str, Any] = {}
    for name, value in params.items():
        path = by_name[name].path()
        out[path] = None if (path == "noise_sigmas" and value == "none") else value
    return out


def _study(search: Search, scale_name: str, seeds: int | None, variants: list[Variant]) -> Study:
    scale = search.scale(scale_name)
    return Study(
        name=f"search-{search.name}",
        title=search.title,
        figure="issue 22",
        comparison="",
        variants=tuple(variants),
        scales={scale_name: scale.study_scale(seeds)},
    )


def trial_seeds(search: Search, scale_name: str, seed: int) -> list[int]:
    """Each trial's first seed (its experiments are seed, seed + 1, ...: ddpg.py)."""
    n = trials_of(search, scale_name)
    per = seeds_per_trial(search, scale_name)
    return [seed * SEED_STRIDE + i * per for i in range(n)]


def heldout_seed(search: Search, scale_name: str, seed: int) -> int:
    """The held-out runs' first seed: after every trial's seeds, so never one of them."""
    return seed * SEED_STRIDE + trials_of(search, scale_name) * seeds_per_trial(search, scale_name)


def trials_of(search: Search, scale_name: str) -> int:
    return search.scale(scale_name).trials or search.trials


def seeds_per_trial(search: Search, scale_name: str) -> int:
    n = search.scale(scale_name).seeds
    if n is not None:
        return n
    overrides = {**search.overrides, **search.scale(scale_name).overrides}
    try:
        experiments = overrides.get("experiments", preset(search.preset).experiments)
    except ValueError as exc:
        raise SearchError(f"preset: {exc}") from None
    return int(experiments)


def _base(
    search: Search, scale_name: str, preset: str, extra: dict[str, Any], seeds: int | None = None
) -> ExperimentConfig:
    overrides = {**search.overrides, **search.scale(scale_name).overrides, **extra}
    study = _study(search, scale_name, seeds, [Variant("v", preset, overrides)])
    try:
        return variant_config(study, study.variants[0], scale_name)
    except StudyError as exc:
        raise SearchError(str(exc)) from None


def trial_config(
    search: Search, scale_name: str, params: dict[str, Any], seed: int
) -> ExperimentConfig:
    """The config of a trial at ``params`` with its first seed ``seed``."""
    scale = search.scale(scale_name)
    extra = {**overrides_of(search, params), "seed": seed}
    return _base(search, scale_name, search.preset, extra, scale.seeds)


def sample_points(search: Search, n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` points drawn from the space with Tune's own domains, from one seeded generator
    (``--seed``): the same seed, the same trials in the same order."""
    rng = np.random.default_rng([seed, 22])
    domains = {d.name: d.domain() for d in search.space}
    points = []
    for _ in range(n):
        point = {}
        for name, dom in domains.items():
            value = dom.sample(random_state=rng)
            point[name] = value.item() if isinstance(value, np.generic) else value
        points.append(point)
    return points


def validate(search: Search, scale_name: str) -> None:
    """Every corner of the space makes a valid config at ``scale_name``; errors name the
    field (``space.switch``...). Also the held-out variants."""
    first = {d.name: d.corners()[0] for d in search.space}
    base = _base(search, scale_name, search.preset, overrides_of(search, first))
    stages = len(base.curriculum or [])
    for d in search.space:
        if d.name.startswith("switch"):
            k = int(d.path().split(".")[1])
            if k >= stages:
                raise SearchError(
                    f"space.{d.name}: preset {search.preset!r} has {stages} stage(s), no stage {k}"
                )
            lo, hi = min(d.corners()), max(d.corners())
            if lo < 1 or hi >= base.episodes:
                raise SearchError(
                    f"space.{d.name}: range {lo}..{hi} must lie inside the run's episodes "
                    f"1..{base.episodes - 1} at scale {scale_name!r} (a stage starts after "
                    "episode 0 and before the last)"
                )
        for value in d.corners():
            try:
                trial_config(search, scale_name, {**first, d.name: value}, 0)
            except SearchError as exc:
                raise SearchError(f"space.{d.name} = {value!r}: {exc}") from None
    heldout_study(search, scale_name, first, 0)  # raises for a bad normal/flexible preset


def heldout_study(search: Search, scale_name: str, best: dict[str, Any], first_seed: int) -> Study:
    """Normal DDPG, the thesis's flexible DDPG and the best schedule on the same held-out
    seeds (``first_seed`` ...), as an ordinary study the study runner trains and judges."""
    scale = search.scale(scale_name)
    common = {**search.overrides, **scale.overrides, "seed": first_seed}
    flexible = dict(common)
    if scale.flexible_switch is not None:
        flexible["curriculum.1.start_episode"] = scale.flexible_switch
    study = Study(
        name=f"search-{search.name}-heldout",
        title=f"{search.title}: the best schedule on held-out seeds",
        figure="issue 22",
        comparison="the schedule the search found, re-run on seeds no trial used, against "
        "normal DDPG and the thesis's flexible DDPG on those same seeds",
        variants=(
            Variant("normal", search.normal, common, label="normal DDPG"),
            Variant("flexible", search.flexible, flexible, label="flexible DDPG (thesis)"),
            Variant(
                "best",
                search.preset,
                {**common, **overrides_of(search, best)},
                label="best searched schedule",
            ),
        ),
        claims=(
            Claim(
                "best-faster-normal",
                "the searched schedule learns faster than normal DDPG (area under the curve)",
                "faster",
                a="best",
                b="normal",
            ),
            Claim(
                "best-faster-flexible",
                "the searched schedule learns faster than the "
                "thesis's flexible DDPG (area under the curve)",
                "faster",
                a="best",
                b="flexible",
            ),
        ),
        scales={scale_name: scale.study_scale(scale.heldout_seeds or scale.seeds)},
    )
    try:
        expand(study, scale_name)
    except StudyError as exc:
        raise SearchError(f"held-out comparison: {exc}") from None
    return study


def search_id(search: Search, scale: str, seed: int, budget: int | None) -> str:
    """``<name>-<scale>-s<seed>-<hash>``: the same search, scale, seed and budget have the
    same id, so running the command again resumes it."""
    blob = json.dumps(
        {"search": search.to_dict(), "scale": scale, "seed": seed, "budget": budget},
        sort_keys=True,
        default=str,
    )
    return f"{search.name}-{scale}-s{seed}-{hashlib.sha256(blob.encode()).hexdigest()[:8]}"
