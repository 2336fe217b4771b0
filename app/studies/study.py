"""A study file: a parameter space over a patient or a closed-loop protocol, and the members it expands into.

    name: speed-window
    kind: patient                  # patient (virtual patient + HeartMate 3, no rig) | closed-loop (hmcl run --fast)
    condition: hf-partial          # patient kind: the condition (a parameter may vary it)
    duration_s: 20                 # patient kind: simulated time per member, s
    protocol: partial-91           # closed-loop kind: a shipped protocol's name, or a path (relative to the file)
    design: {kind: grid}           # grid: every combination | random: {kind: random, members: N, seed: S}
    parameters:                    # name -> {values: [...]} | {low, high, steps} (grid) | {low, high} (random)
      pump_speed_rpm: {low: 3000, high: 7000, steps: 9}
      condition: {values: [hf-partial, hf-full]}

Numeric parameters and their ranges are the run's live parameters (limits.LIVE_PARAMETERS: hr_bpm,
pump_speed_rpm, contractility, systemic_resistance, blood_volume_change_mL); `condition` takes condition names;
the closed-loop kind also takes `controller`, `realism` (profile names) and `seed`. A member sets them on every
patient segment of its protocol (closed-loop) or on its patient (patient). Files are validated like protocols:
one line per problem naming file, line and field (protocol.parse_yaml_model).
"""

import itertools
import math
from pathlib import Path
from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, model_validator

from app.engine.control.controller import CONTROLLERS
from app.engine.limits import LIVE_PARAMETERS, SIMULATION_DURATION_S
from app.engine.physiology.patient_params import CONDITION_ALIASES, CONDITION_NAMES
from app.engine.plant.realism import REALISM_PROFILES
from app.engine.protocols.protocol import Protocol, ProtocolError, _field_error, load_protocol, parse_yaml_model

NUMERIC_PARAMETERS = tuple(name for name in LIVE_PARAMETERS if name != "pressure_pole_rad_s")
"""Numeric parameters a study may vary (limits.LIVE_PARAMETERS ranges)."""
CHOICE_PARAMETERS = {"condition": CONDITION_NAMES + tuple(CONDITION_ALIASES), "controller": tuple(CONTROLLERS),
                     "realism": tuple(REALISM_PROFILES)}
"""Parameters that take names, and the names allowed."""
CLOSED_LOOP_ONLY = ("controller", "realism", "seed")
"""Parameters of the closed-loop kind only (the patient kind has no controller, rig or noise)."""
MAX_MEMBERS = 100_000
"""Most members one study expands into."""
SHIPPED_PROTOCOLS = Path(__file__).resolve().parents[2] / "protocols"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Values(_Strict):
    """The listed values, in order."""

    values: Annotated[list[Union[float, str]], Field(min_length=1)]


class Span(_Strict):
    """From low to high: `steps` evenly spaced values (grid), or uniform draws (random)."""

    low: float
    high: float
    steps: Annotated[int, Field(ge=1, le=10_000)] | None = None

    @model_validator(mode="after")
    def _ordered(self):
        if not self.high >= self.low:
            raise ValueError(f"high {self.high:g} is below low {self.low:g}")
        return self


Space = Annotated[Union[Annotated[Values, Tag("values")], Annotated[Span, Tag("span")]],
                  Discriminator(lambda v: "values" if "values" in (v if isinstance(v, dict) else vars(v)) else "span")]
"""A parameter's space: its values, or a span (the errors name the one the entry looks like)."""


class Design(_Strict):
    """grid: every combination of the parameters' values; random: `members` draws with `seed`."""

    kind: Literal["grid", "random"] = "grid"
    members: Annotated[int, Field(ge=1, le=MAX_MEMBERS)] | None = None
    seed: Annotated[int, Field(ge=0)] = 0


class Study(_Strict):
    """A validated study file (module docstring)."""

    name: Annotated[str, Field(min_length=1)]
    description: str = ""
    kind: Literal["patient", "closed-loop"]
    condition: str | None = None
    duration_s: Annotated[float, Field(gt=SIMULATION_DURATION_S.low, le=SIMULATION_DURATION_S.high)] | None = None
    protocol: str | None = None
    design: Design = Design()
    parameters: Annotated[dict[str, Space], Field(min_length=1)]

    @model_validator(mode="after")
    def _consistent(self):
        if self.kind == "patient":
            if self.condition is None or self.duration_s is None or self.protocol is not None:
                raise ValueError("a patient study needs condition and duration_s, and no protocol")
        elif self.protocol is None or self.condition is not None or self.duration_s is not None:
            raise ValueError("a closed-loop study needs protocol, and no condition or duration_s")
        if self.condition is not None and self.condition not in CHOICE_PARAMETERS["condition"]:
            raise ValueError(f"condition '{self.condition}' is unknown (allowed: "
                             f"{', '.join(CHOICE_PARAMETERS['condition'])})")
        for name, space in self.parameters.items():
            try:
                _check_space(self.kind, self.design.kind, name, space)
            except ValueError as error:
                raise _field_error(f"parameters.{name}", str(error)) from None
        if self.design.kind == "random" and self.design.members is None:
            raise ValueError("a random design needs members")
        if self.design.kind == "grid" and self.design.members is not None:
            raise ValueError("members goes with a random design only (a grid has one member per combination)")
        if self.design.kind == "grid" and math.prod(len(grid_values(s)) for s in self.parameters.values()) > MAX_MEMBERS:
            raise ValueError(f"the grid has more than {MAX_MEMBERS} members")
        return self


def _check_space(kind: str, design: str, name: str, space) -> None:
    """ValueError naming the parameter unless its space fits the study's kind, its design and its range."""
    known = NUMERIC_PARAMETERS + tuple(CHOICE_PARAMETERS) + ("seed",)
    if name not in known:
        raise ValueError(f"parameter '{name}' is unknown (allowed: {', '.join(known)})")
    if kind == "patient" and name in CLOSED_LOOP_ONLY:
        raise ValueError(f"parameter '{name}' needs a closed-loop study")
    if name in CHOICE_PARAMETERS:
        if not isinstance(space, Values) or any(v not in CHOICE_PARAMETERS[name] for v in space.values):
            raise ValueError(f"parameter '{name}' takes values from: {', '.join(CHOICE_PARAMETERS[name])}")
        return
    values = space.values if isinstance(space, Values) else [space.low, space.high]
    if any(isinstance(v, str) for v in values):
        raise ValueError(f"parameter '{name}' takes numbers")
    if name == "seed":
        if any(v < 0 or v != int(v) for v in values) or isinstance(space, Span):
            raise ValueError("parameter 'seed' takes a list of whole numbers of 0 or more")
        return
    spec = LIVE_PARAMETERS[name]
    bad = [v for v in values if not spec.allowed.contains(v)]
    if bad:
        raise ValueError(f"parameter '{name}': {bad[0]:g} {spec.unit} is outside the allowed range "
                         f"{spec.allowed.low:g}-{spec.allowed.high:g} {spec.unit}")
    if isinstance(space, Span) and design == "grid" and space.steps is None:
        raise ValueError(f"parameter '{name}': a grid needs steps (or values)")


def grid_values(space) -> list:
    """The values a parameter takes in a grid."""
    if isinstance(space, Values):
        return list(space.values)
    return list(np.linspace(space.low, space.high, space.steps)) if space.steps > 1 else [space.low]


def members(study: Study) -> list[dict]:
    """Every member's parameters (name -> value), in a fixed order: the grid's combinations (the first parameter
    slowest), or the random design's draws (each parameter uniform in its span, or one of its values)."""
    names = list(study.parameters)
    if study.design.kind == "grid":
        return [dict(zip(names, map(_plain, combo)))
                for combo in itertools.product(*(grid_values(study.parameters[n]) for n in names))]
    rng = np.random.default_rng(study.design.seed)
    draws = []
    for _ in range(study.design.members):
        member = {}
        for name in names:
            space = study.parameters[name]
            member[name] = (_plain(space.values[rng.integers(len(space.values))]) if isinstance(space, Values)
                            else float(rng.uniform(space.low, space.high)))
        draws.append(member)
    return draws


def _plain(value):
    """A numpy scalar as a Python one (results stay JSON-able)."""
    return value.item() if isinstance(value, np.generic) else value


def load_study(path: str | Path) -> tuple[Study, Protocol | None]:
    """Read and validate a study file and, for the closed-loop kind, its protocol; ProtocolError (file, line, field)
    if either is bad."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ProtocolError(str(path), [(None, "", f"cannot read ({error.strerror})")]) from None
    study = parse_yaml_model(text, str(path), Study, "a study")
    if study.kind == "patient":
        return study, None
    shipped = SHIPPED_PROTOCOLS / f"{study.protocol}.yaml"
    return study, load_protocol(shipped if shipped.exists() else path.parent / study.protocol)
