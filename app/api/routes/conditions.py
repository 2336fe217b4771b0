"""GET /conditions: the patient condition library (app/engine/physiology/data/patients), for protocol segments.

Lists each condition with its description, default pump speed and heart rate (what a change of
condition in the dashboard proposes), whether a pump is implanted, the circulation, sources and
targets. The data is read once from the validated files.
"""

from functools import lru_cache

from fastapi import APIRouter
from pydantic import BaseModel

from app.api.auth import Viewer
from app.api.problems import responses
from app.engine.physiology.patient_params import CONDITION_ALIASES, Target
from app.engine.physiology.conditions import library

router = APIRouter(tags=["conditions"])


class ConditionInfo(BaseModel):
    """One condition of the library, clinical units."""

    name: str
    aliases: list[str]
    """Other names a protocol may use (partial, full)."""
    description: str
    default_pump_speed_rpm: float
    default_heart_rate_bpm: float
    pump: bool
    """False: no blood pump implanted."""
    circulation: str
    """closed (finite blood volume) or open (fixed venous pressures)."""
    sources: list[str]
    targets: list[Target]


@lru_cache(maxsize=1)
def _conditions() -> tuple[ConditionInfo, ...]:
    return tuple(ConditionInfo(
        name=c.name, aliases=[a for a, n in CONDITION_ALIASES.items() if n == c.name], description=c.description,
        default_pump_speed_rpm=c.default_pump_speed_rpm, default_heart_rate_bpm=c.default_heart_rate_bpm,
        pump=c.pump, circulation=c.parameters.circulation, sources=c.sources, targets=c.targets)
        for c in library())


@router.get("/conditions", summary="The patient condition library with default speed, heart rate and targets",
            responses=responses(401))
async def conditions(_: Viewer) -> list[ConditionInfo]:
    return list(_conditions())
