"""A study file: a parameter space over a patient or a closed-loop protocol, and the members it expands into.

    name: speed-window
    kind: patient                  # patient (virtual patient + HeartMate 3, no rig) | closed-loop (hmcl run --fast)
    condition: hf-partial          # patient kind: the condition (a parameter may vary it)
    duration_s: 20                 # patient kind: simulated time per member, s
    protocol: partial-91           # closed-loop kind: a shipped protocol's name, or a path (relative to the file)
    design: {kind: grid}           # grid: every combination | random: {kind: random, members: N, seed: S}
                                   # | sobol: {kind: sobol, n: 256, seed: S} | morris: {kind: morris, trajectories: 20,
                                   #   levels: 4, seed: S} (sensitivity designs, app/studies/sensitivity.py)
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
from app.engine.protocols.protocol import Protocol, ProtocolError, field_error, load_protocol, parse_yaml_model

NUMERIC_PARAMETERS = tuple(name for name in LIVE_PARAMETERS if name != "pressure_pole_rad_s")
"""Numeric parameters a study may vary (limits.LIVE_PARAMETERS ranges)."""
CHOICE_PARAMETERS = {"condition": CONDITION_NAMES + tuple(CONDITION_ALIASES), "controller": tuple(CONTROLLERS),
                     "realism": tuple(REALISM_PROFILES)}
"""Parameters that take names, and the names allowed."""
CLOSED_LOOP_ONLY = ("controller", "realism", "seed")
"""Parameters of the closed-loop kind only (the patient kind has no controller, rig or noise)."""
SENSITIVITY_DESIGNS = ("sobol", "morris")
"""Designs whose members are a SALib sample and whose results include sensitivity indices."""
MAX_MEMBERS = 100_000
"""Most members one study expands into."""
SHIPPED_PROTOCOLS = Path(__file__).resolve().parents[2] / "protocols"
SHIPPED_STUDIES = Path(__file__).resolve().parents[2] / "studies"
"""The example study files shipped with hmcl."""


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
    """grid: every combination of the parameters' values; random: `members` draws with `seed`; sobol: SALib's
    Saltelli sample of base size `n` (a power of 2); morris: SALib's `trajectories` Morris trajectories on `levels`
    levels (sensitivity.py)."""

    kind: Literal["grid", "random", "sobol", "morris"] = "grid"
    members: Annotated[int, Field(ge=1, le=MAX_MEMBERS)] | None = None
    seed: Annotated[int, Field(ge=0)] = 0
    n: Annotated[int, Field(ge=2, le=MAX_MEMBERS)] | None = None
    """sobol: the base sample size N (members = N x (parameters + 2))."""
    trajectories: Annotated[int, Field(ge=2, le=MAX_MEMBERS)] | None = None
    """morris: the trajectories r (members = r x (parameters + 1))."""
    levels: Annotated[int, Field(ge=2, le=100)] | None = None
    """morris: the grid levels p (even, Morris 1991)."""

    @model_validator(mode="after")
    def _fields_of_kind(self):
        wanted = {"grid": (), "random": ("members",), "sobol": ("n",), "morris": ("trajectories", "levels")}
        for name in ("members", "n", "trajectories", "levels"):
            given = getattr(self, name) is not None
            if given != (name in wanted[self.kind]):
                raise field_error(name, f"a {self.kind} design {'takes no' if given else 'needs'} {name}"
                                        f" ({', '.join(wanted[self.kind]) or 'no size: one member per combination'})")
        if self.kind == "sobol" and self.n & (self.n - 1):
            raise field_error("n", f"{self.n} is not a power of 2 (the Sobol' sequence's balance properties, which "
                                   f"SALib's Saltelli sample relies on, need one: e.g. {1 << self.n.bit_length() - 1})")
        if self.kind == "morris" and self.levels % 2:
            raise field_error("levels", f"{self.levels} is odd (Morris' design needs an even number of levels)")
        return self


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
                raise field_error(f"parameters.{name}", str(error)) from None
        if member_count(self) > MAX_MEMBERS:
            raise field_error("design", f"the design has {member_count(self)} members, more than {MAX_MEMBERS}")
        return self


def _check_space(kind: str, design: str, name: str, space) -> None:
    """ValueError naming the parameter unless its space fits the study's kind, its design and its range."""
    known = NUMERIC_PARAMETERS + tuple(CHOICE_PARAMETERS) + ("seed",)
    if name not in known:
        raise ValueError(f"parameter '{name}' is unknown (allowed: {', '.join(known)})")
    if kind == "patient" and name in CLOSED_LOOP_ONLY:
        raise ValueError(f"parameter '{name}' needs a closed-loop study")
    if design in SENSITIVITY_DESIGNS and not (isinstance(space, Span) and name in NUMERIC_PARAMETERS):
        raise ValueError(f"a {design} design varies numeric parameters over a span {{low, high}} "
                         f"(allowed: {', '.join(NUMERIC_PARAMETERS)}), not '{name}' as listed values")
    if design in SENSITIVITY_DESIGNS and (space.steps is not None or not space.high > space.low):
        raise ValueError(f"a {design} design needs high above low and no steps")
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


def member_count(study: Study) -> int:
    """How many members the study's design expands into (without expanding it)."""
    design, count = study.design, len(study.parameters)
    return {"grid": lambda: math.prod(len(grid_values(s)) for s in study.parameters.values()),
            "random": lambda: design.members, "sobol": lambda: design.n * (count + 2),
            "morris": lambda: design.trajectories * (count + 1)}[design.kind]()


def members(study: Study) -> list[dict]:
    """Every member's parameters (name -> value), in a fixed order: the grid's combinations (the first parameter
    slowest), the random design's draws (each parameter uniform in its span, or one of its values), or the rows of
    SALib's sample for a sensitivity design (sensitivity.sample)."""
    names = list(study.parameters)
    if study.design.kind in SENSITIVITY_DESIGNS:
        from app.studies.sensitivity import sample

        return [dict(zip(names, map(float, row))) for row in sample(study)]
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


def parse_study(text: str, source: str, protocol_dir: Path | None = None) -> tuple[Study, Protocol | None]:
    """Validate a study's YAML text and, for the closed-loop kind, load its protocol: a shipped one by name, or
    (protocol_dir given: a file's own directory) a path relative to protocol_dir. ProtocolError (source, line,
    field) if either is bad."""
    study = parse_yaml_model(text, source, Study, "a study")
    if study.kind == "patient":
        return study, None
    shipped = SHIPPED_PROTOCOLS / f"{study.protocol}.yaml"
    if Path(study.protocol).name == study.protocol and shipped.exists():
        return study, load_protocol(shipped)
    if protocol_dir is None:
        raise ProtocolError(source, [(None, "protocol", f"'{study.protocol}' is not a shipped protocol (allowed: "
                                      f"{', '.join(sorted(p.stem for p in SHIPPED_PROTOCOLS.glob('*.yaml')))})")])
    return study, load_protocol(protocol_dir / study.protocol)


def load_study(path: str | Path) -> tuple[Study, Protocol | None]:
    """Read and validate a study file (parse_study; its protocol may be a path relative to the file)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ProtocolError(str(path), [(None, "", f"cannot read ({error.strerror})")]) from None
    return parse_study(text, str(path), path.parent)
