"""``/api/presets``: the thesis's experiments as configs, with their curricula resolved to
the 0/1 tables the page edits."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Path

from flexrl_app.schemas import PresetOut, StageRow
from flexrl_core.config import ExperimentConfig
from flexrl_core.presets import Preset, presets

router = APIRouter(prefix="/api/presets", tags=["presets"])


def stage_rows(config: ExperimentConfig) -> list[StageRow]:
    return [StageRow(**row) for row in config.build_curriculum().table()]


def preset_out(p: Preset) -> PresetOut:
    return PresetOut(
        name=p.name, description=p.description, config=p.config, stages=stage_rows(p.config)
    )


@router.get("", response_model=list[PresetOut])
def list_presets() -> list[PresetOut]:
    return [preset_out(p) for p in presets().values()]


@router.get("/{name}", response_model=PresetOut, responses={404: {"description": "unknown"}})
def get_preset(name: str = Path(max_length=100)) -> PresetOut:
    table = presets()
    if name not in table:
        raise HTTPException(404, f"unknown preset {name!r}; presets: {', '.join(table)}")
    return preset_out(table[name])
