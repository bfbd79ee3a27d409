"""``/api/config``: the ExperimentConfig JSON schema (fields, types, bounds, the thesis's
defaults and each field's description) and a validation endpoint, so the page builds its
form from the library's one definition and shows errors at the field before launching."""

from __future__ import annotations

import ast
import inspect
import itertools
import textwrap
from functools import cache
from typing import Any

from fastapi import APIRouter
from pydantic import BaseModel, ValidationError

from app.deps import invalid
from flexrl_core.config import ExperimentConfig, StageConfig, parse_config

router = APIRouter(prefix="/api/config", tags=["config"])


def _attribute_docstrings(model: type[BaseModel]) -> dict[str, str]:
    """The string under each field of ``model``'s class body (the config documents its
    fields that way, CleanRL style). pydantic only puts these into the schema with
    ``use_attribute_docstrings=True``, which flexrl_core/config.py does not set."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(model)))
    except (OSError, TypeError, SyntaxError):  # no source (e.g. a frozen build)
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs = {}
    for node, after in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = inspect.cleandoc(after.value.value)
    return docs


@cache
def config_schema() -> dict[str, Any]:
    schema = ExperimentConfig.model_json_schema()
    targets = [(schema, ExperimentConfig)]
    stage_def = schema.get("$defs", {}).get(StageConfig.__name__)
    if stage_def is not None:
        targets.append((stage_def, StageConfig))
    for target, model in targets:
        for name, doc in _attribute_docstrings(model).items():
            prop = target.get("properties", {}).get(name)
            if prop is not None:
                prop.setdefault("description", doc)
    return schema


@router.get("/schema")
def get_schema() -> dict[str, Any]:
    """JSON schema of ExperimentConfig: types, bounds, defaults (thesis Table 4) and a
    description of every field."""
    return config_schema()


@router.post("/validate", response_model=ExperimentConfig)
def validate_config(body: dict[str, Any]) -> ExperimentConfig:
    """Validate a config without creating a run; 422 names every offending field."""
    try:
        return parse_config(body)
    except ValidationError as exc:
        raise invalid(exc, ("body",)) from None
