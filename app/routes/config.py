"""``/api/config``: the ExperimentConfig JSON schema (fields, types, bounds, the thesis's
defaults and each field's description) and a validation endpoint, so the page builds its
form from the library's one definition and shows errors at the field before launching."""

from __future__ import annotations

from functools import cache
from typing import Any

from fastapi import APIRouter
from pydantic import ValidationError

from flexrl_app.deps import invalid
from flexrl_core.config import ExperimentConfig, parse_config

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
def validate_config(body: dict[str, Any]) -> ExperimentConfig:
    """Validate a config without creating a run; 422 names every offending field."""
    try:
        return parse_config(body)
    except ValidationError as exc:
        raise invalid(exc, ("body",)) from None
