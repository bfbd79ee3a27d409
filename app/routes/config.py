"""``/api/config``: the ExperimentConfig JSON schema (fields, types, bounds, the thesis's
defaults and each field's description) and a validation endpoint, so the page builds its
form from the library's one definition and shows errors at the field before launching."""

from __future__ import annotations

import re
from functools import cache
from typing import Any

from fastapi import APIRouter, HTTPException
from pydantic import ValidationError

from flexrl_app.deps import JobsDep, describe_errors
from flexrl_app.routes.runs import check_runnable
from flexrl_core.config import ExperimentConfig, parse_config
from flexrl_core.curriculum import Curriculum
from flexrl_core.tasks import task_names, task_spec

router = APIRouter(prefix="/api/config", tags=["config"])


@cache
def config_schema() -> dict[str, Any]:
    """ExperimentConfig's schema; field descriptions are the docstrings under the fields
    (``use_attribute_docstrings`` in flexrl_core/config.py)."""
    return ExperimentConfig.model_json_schema()


@router.get("/schema")
def get_schema() -> dict[str, Any]:
    """JSON schema of ExperimentConfig: types, bounds, defaults (thesis Table 4) and a
    description of every field."""
    return config_schema()


# The body is read as a plain mapping, so that every problem is reported at its field by
# one formatter; the schema still documents it as an ExperimentConfig.
@router.post(
    "/validate",
    response_model=ExperimentConfig,
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": {"$ref": "#/components/schemas/ExperimentConfig"}}
            },
        }
    },
)
def validate_config(body: dict[str, Any], jobs: JobsDep) -> ExperimentConfig:
    """Validate a config without creating a run; 422 names every offending field, all at
    once: the config's own checks (curriculum stages, task, algorithm) are reported even
    where a field (e.g. ``experiments = 0``) fails too, and every stage's problem at its
    stage (see :func:`config_problems`). A valid config this server would not train is a
    422 as launching it would be (``runs.check_runnable``: too large for its memory
    budget, at the fields that make it large; CUDA absent; bf16 emulated)."""
    try:
        config = parse_config(body)
    except ValidationError:
        raise HTTPException(status_code=422, detail=config_problems(body)) from None
    check_runnable(config, ["body"], jobs)
    return config


_STAGE_MSG = re.compile(r"^curriculum stage (\d+)")


def config_problems(body: dict[str, Any]) -> list[dict[str, Any]]:
    """Every problem of a config body, each at its field (``[]`` when it is valid).

    pydantic runs the config's own checks (``ExperimentConfig._check_against_task``) only
    when every field is valid, and the curriculum stops at its first bad stage (issue 13
    item 3: ``experiments = 0`` hid a stage error). So, after the first pass: the body is
    checked again with the failing fields left at their defaults, and each stage is
    checked against the one before it on its own; what these find is added, once."""
    try:
        parse_config(body)
        return []
    except ValidationError as exc:
        out = describe_errors(exc, ("body",))
    seen = {(tuple(p["loc"]), p["msg"]) for p in out}

    def add(problems: list[dict[str, Any]]) -> None:
        for p in problems:
            key = (tuple(p["loc"]), p["msg"])
            if key not in seen:
                seen.add(key)
                out.append(p)

    fields = set(ExperimentConfig.model_fields)
    bad = {p["loc"][1] for p in out if len(p["loc"]) > 1 and p["loc"][1] in fields}
    if bad - {"curriculum", "task"}:
        rest = {k: v for k, v in body.items() if k not in bad or k in ("curriculum", "task")}
        try:
            parse_config(rest)
        except ValidationError as exc:
            again = describe_errors(exc, ("body",))
            # a check against a field that was itself wrong (e.g. stage starts past a bad
            # `episodes`) would be against its default: not reported
            add(
                [
                    p
                    for p in again
                    if not any(f"{f} " in p["msg"] or p["loc"][1:2] == [f] for f in bad)
                ]
            )
    add(_stage_problems(body))
    if "episodes" not in bad:
        add(_start_problems(body))
    return out


def _start_problems(body: dict[str, Any]) -> list[dict[str, Any]]:
    """Every stage that starts at or past the run's end, with the config's own message
    (``ExperimentConfig._check_against_task`` checks it only for the last stage, and only
    once the curriculum built: a stage that also closes an entry hid it, issue 21.5)."""
    stages = body.get("curriculum")
    episodes = body.get("episodes", ExperimentConfig.model_fields["episodes"].default)
    if not isinstance(stages, list) or isinstance(episodes, bool) or not isinstance(episodes, int):
        return []
    out = []
    for k, stage in enumerate(stages):
        start = stage.get("start_episode") if isinstance(stage, dict) else None
        if isinstance(start, int) and not isinstance(start, bool) and start >= episodes > 0:
            msg = (
                f"curriculum stage {k} starts at episode {start} but the run has only "
                f"{episodes} episodes"
            )
            out.append({"loc": ["body", "curriculum", k], "msg": msg, "type": "value_error"})
    return out


def _stage_problems(body: dict[str, Any]) -> list[dict[str, Any]]:
    """Each stage checked with the stage before it alone (``flexrl_core.curriculum`` stops
    at the first bad stage); located at ``["body", "curriculum", k]``."""
    stages = body.get("curriculum")
    task = body.get("task", ExperimentConfig.model_fields["task"].default)
    if not isinstance(stages, list) or len(stages) < 2 or task not in task_names():
        return []
    spec, out = task_spec(task), []
    for k in range(1, len(stages)):
        prev, stage = stages[k - 1], stages[k]
        if not (isinstance(prev, dict) and isinstance(stage, dict)):
            continue
        # the starts' order is the whole curriculum's check; here the entries only
        pair = [{**prev, "start_episode": 0}, {**stage, "start_episode": 1}]
        at = _stage_problem(spec, pair, k - 1, out)
        if at == k - 1:  # the stage before failed on its own: check this one alone too
            _stage_problem(spec, [{**stage, "start_episode": 0}], k, out)  # (issue 41 §11)
    return out


def _stage_problem(
    spec: Any, stages: list[dict[str, Any]], first: int, out: list[dict[str, Any]]
) -> int | None:
    """The first problem of ``stages`` (stage ``first`` onwards of the body's curriculum),
    appended to ``out`` at its stage; that stage's index, or None."""
    try:
        Curriculum(spec, stages)
    except ValueError as exc:
        msg = str(exc)
        m = _STAGE_MSG.match(msg)
        if m is None:
            return None
        at = first + int(m.group(1))
        msg = _STAGE_MSG.sub(f"curriculum stage {at}", msg, count=1)
        out.append({"loc": ["body", "curriculum", at], "msg": msg, "type": "value_error"})
        return at
    return None
