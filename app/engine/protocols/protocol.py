"""Protocols as data: validated experiment plans and their expansion into set-points over time.

A protocol (YAML in `protocols/`, DESIGN.md) names the rig design, the controller and its settings,
the realism settings of the simulated rig, and an ordered list of segments (MODEL.md §10):

- a *patient* segment runs the virtual patient in a condition of the library (`hf-partial`, `hf-full`,
  `hypovolemia`, ...; `partial` / `full` stay as aliases; optionally with parameter overrides), at a heart
  rate and a pump speed (default: the condition's own);
- a *references* segment has no patient: the reservoir set-points are explicit, with steps at given
  times (the decoupling experiment, thesis section 3.1.1).

Each segment is entered by a step or a linear ramp (heart rate, pump speed and patient parameters
such as the ESPVR peak go from the previous segment's values to this one's over ramp_s), and may name
an analysis window (offsets within the segment) over which metrics are taken (MODEL.md §9).

`load_protocol(path)` validates with pydantic (unknown fields forbidden, ranges from limits.py) and
reports every error with the file, the YAML line, the field and the allowed range. `Schedule` expands
a protocol once; `Schedule.at(t)` is a bisection plus, during a ramp, a linear interpolation.
"""

import bisect
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, NamedTuple

import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError

from app.engine.control.reference import ReferencePoles
from app.engine.limits import (
    BLOOD_VOLUME_CHANGE_ML,
    CONTRACTILITY_FACTOR,
    HEART_RATE_BPM,
    LEVEL_LAW_GAIN,
    PRESSURE_LEARNING_GAIN,
    PRESSURE_LEARNING_LEAD_MS,
    LEVEL_WARN_MM,
    PATIENT_INPUTS,
    PUMP_SPEED_RPM,
    REFERENCE_PRESSURE_MMHG,
    SEGMENT_DURATION_S,
    SISO_DESIGN_HEAD_MMHG,
    SYSTEMIC_RESISTANCE_FACTOR,
    Range,
)
from app.engine.physiology.patient_params import PATIENT_SET_NAMES, PatientSet, patient_set_with_overrides
from app.engine.plant.realism import REALISM_PROFILES, Realism
from app.engine.plant.rig_params import RigParams
from app.units import gauge_mmhg_to_abs_pa, m_to_mm, mm_to_m

TIME_TOLERANCE_S = 1e-9
"""A change at time T applies from a step starting at t ≥ T − this (absorbs rounding of t = k·dt), s."""


@dataclass(frozen=True)
class _RangeValidator(AfterValidator):
    """AfterValidator that also states its range as JSON Schema minimum/maximum (for generated forms)."""

    allowed: Range

    def __get_pydantic_json_schema__(self, schema, handler):
        return {**handler(schema), "minimum": self.allowed.low, "maximum": self.allowed.high}


def _in_range(allowed: Range, unit: str):
    """Validator: the value, or ValueError naming it and the allowed range with its unit."""
    def check(value: float) -> float:
        if not allowed.contains(value):
            raise ValueError(f"{value:g} {unit} is outside the allowed range {allowed.low:g}-{allowed.high:g} {unit}")
        return value
    return _RangeValidator(check, allowed)


HeartRate = Annotated[float, _in_range(HEART_RATE_BPM, "bpm")]
PumpSpeed = Annotated[float, _in_range(PUMP_SPEED_RPM, "rpm")]
Contractility = Annotated[float, _in_range(CONTRACTILITY_FACTOR, "x condition")]
SystemicResistance = Annotated[float, _in_range(SYSTEMIC_RESISTANCE_FACTOR, "x condition")]
VolumeChange = Annotated[float, _in_range(BLOOD_VOLUME_CHANGE_ML, "mL")]
Duration = Annotated[float, _in_range(SEGMENT_DURATION_S, "s")]
Offset = Annotated[float, _in_range(Range(0.0, SEGMENT_DURATION_S.high), "s")]
Pressure = Annotated[float, _in_range(REFERENCE_PRESSURE_MMHG, "mmHg")]
Level = Annotated[float, _in_range(LEVEL_WARN_MM, "mm")]
Fraction = Annotated[float, _in_range(LEVEL_LAW_GAIN, "per beat")]
LearningFraction = Annotated[float, _in_range(PRESSURE_LEARNING_GAIN, "per beat")]
LearningTime = Annotated[float, _in_range(PRESSURE_LEARNING_LEAD_MS, "ms")]


def field_error(field: str, message: str) -> PydanticCustomError:
    """A model-level error that points at one field (dotted path below the model) for the line lookup."""
    return PydanticCustomError("protocol_field", "{field}: {message}", {"field": field, "message": message})


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LevelLawSettings(_Strict):
    """Cycle-to-cycle level law on the pinch valve, atraumatic design ((2.62)-(2.64), control/level_ilc.py)."""

    kp: Fraction = 0.5
    """Proportional gain: fraction of the mean level error cleared in the next beat, − (0-2)."""
    ki: Fraction = 0.1
    """Integral gain per beat, − (0-2)."""


class PressureLearningSettings(_Strict):
    """Repetitive learning of the pressure channels over the cardiac phase, `mimo-ff` only
    (control/pressure_learning.py; issue 14)."""

    enabled: bool = True
    """Whether mimo-ff learns; off, it is the plain reference feedforward (also a live change, pressure_learning)."""
    gain_per_beat: LearningFraction = 0.3
    """γ: fraction of the repeating error cleared per beat, −."""
    leak_per_beat: LearningFraction = 0.05
    """λ: fraction of the learnt correction forgotten per beat, − (leaves λ/(γ + λ) of the repeating error)."""
    lead_ms: LearningTime = 15.0
    """L: how much earlier in the beat an error is corrected, ms: the loop's lag, measurement delay + valve lag +
    1/a_k0, is 10 ms on the ideal rig and 20 ms on the thesis-rig; 15 ms converges on both (on the thesis-rig,
    10-25 ms do; 0 and 30 ms diverge to the memory's bound)."""
    half_width_ms: LearningTime = 12.0
    """W: half-width of the triangular spread of each correction over the phase, ms (the learning's low-pass; with
    8 ms and λ = 0.02 a 30 Hz content grew over a minute on the ideal and default rigs). At most the lead."""

    @model_validator(mode="after")
    def _spread_behind_the_lead(self):
        if self.half_width_ms > self.lead_ms:
            raise field_error("half_width_ms", f"{self.half_width_ms:g} ms must not exceed lead_ms "
                                                f"{self.lead_ms:g} ms (a correction is spread over phases already past)")
        return self


class SisoSettings(_Strict):
    """SISO baseline (section 3.2.1, control/siso.py)."""

    design_head_mmHg: Annotated[float, _in_range(SISO_DESIGN_HEAD_MMHG, "mmHg")] = 42.7
    """Head at which the pinch-valve level loop linearises Q_hv = u3 H, mmHg (mean H in partial support,
    section 3.2.2)."""


class ControllerSettings(_Strict):
    """Which controller runs and its settings; every group has thesis defaults (Table 3.2, section 3.2)."""

    kind: Literal["siso", "mimo", "mimo-ff"] = "mimo"
    """siso: PI baseline; mimo: feedback linearisation (2.52)/(2.58); mimo-ff: mimo with reference feedforward."""
    reference_poles: ReferencePoles = ReferencePoles()
    """Reference behaviour G_c1 = G_c2, G_c3 (Table 3.2); also sets e* = G_c w − y (MODEL.md §9)."""
    level_law: LevelLawSettings = LevelLawSettings()
    """Atraumatic level law gains."""
    siso: SisoSettings = SisoSettings()
    """SISO baseline settings."""
    pressure_learning: PressureLearningSettings = PressureLearningSettings()
    """mimo-ff's learning of the repeating pressure error."""


class RealismSettings(_Strict):
    """How real the simulated rig is: a named profile of sensor errors, delay, lag and mismatch, and a seed."""

    profile: Literal[tuple(REALISM_PROFILES)] = "default"
    """default: sensor noise and offsets, delay, valve lag, ±3 % mismatch; ideal: the plant is the model;
    thesis-rig: as imperfect as the thesis's rig (realism.THESIS_RIG)."""
    seed: Annotated[int, Field(ge=0)] = 0
    """Seed of the offsets, mismatch factors and noise, so that a run is reproducible."""

    def realism(self) -> Realism:
        """The profile's Realism parameters."""
        return REALISM_PROFILES[self.profile]


class Condition(_Strict):
    """A shipped patient set (PATIENT_SET_NAMES) with optional overrides of its fields (clinical units)."""

    base: Annotated[str, Field(json_schema_extra={"enum": list(PATIENT_SET_NAMES)})]
    """Name of the shipped set: a condition of the library (patient_params.CONDITION_NAMES), an alias
    (partial, full: the thesis's, MODEL.md §4) or simaan2009 (PATIENT.md §3)."""
    overrides: dict[str, float] = {}
    """Field -> value, e.g. {p_peak_mmHg: 60}; ranges from patient_params."""

    @model_validator(mode="before")
    @classmethod
    def _name_alone(cls, data):
        return {"base": data} if isinstance(data, str) else data

    @field_validator("base")
    @classmethod
    def _known_base(cls, value: str) -> str:
        if value not in PATIENT_SET_NAMES:
            raise ValueError(f"'{value}' is not a patient set (allowed: {', '.join(PATIENT_SET_NAMES)})")
        return value

    @model_validator(mode="after")
    def _overrides_valid(self):
        for key, value in self.overrides.items():
            try:
                patient_set_with_overrides(self.base, {key: value})
            except ValueError as error:
                raise field_error(f"overrides.{key}", str(error)) from None
        try:
            patient_set_with_overrides(self.base, self.overrides)
        except ValueError as error:
            raise field_error("overrides", str(error)) from None
        return self

    def patient_set(self) -> PatientSet:
        """The resolved, validated patient set."""
        return patient_set_with_overrides(self.base, self.overrides)


class AnalysisWindow(_Strict):
    """Where metrics are taken: offsets from the start of the segment, s."""

    start_s: Offset
    end_s: Offset

    @model_validator(mode="after")
    def _ordered(self):
        if self.end_s <= self.start_s:
            raise field_error("end_s", f"{self.end_s:g} s must be after start_s {self.start_s:g} s")
        return self


class ReferenceSetPoints(_Strict):
    """Explicit set-points of the three outputs (MODEL.md §5: y = p_LV, p_AO, h_AO)."""

    p_lv_mmHg: Pressure
    """LV reservoir pressure, mmHg gauge."""
    p_ao_mmHg: Pressure
    """AO reservoir pressure, mmHg gauge."""
    h_ao_mm: Level = m_to_mm(RigParams().level_target_m)
    """AO fluid level, mm (default: the target level of Table 2.4, 35 mm)."""


class ReferenceStep(_Strict):
    """At t_s after the segment start, the named set-points jump to new values (the others hold)."""

    t_s: Offset
    p_lv_mmHg: Pressure | None = None
    p_ao_mmHg: Pressure | None = None
    h_ao_mm: Level | None = None

    @model_validator(mode="after")
    def _changes_something(self):
        if self.p_lv_mmHg is None and self.p_ao_mmHg is None and self.h_ao_mm is None:
            raise field_error("t_s", "a step must set at least one of p_lv_mmHg, p_ao_mmHg, h_ao_mm")
        return self


class ExplicitReferences(_Strict):
    """Reference set-points without a patient: initial values and steps in increasing time."""

    initial: ReferenceSetPoints
    steps: list[ReferenceStep] = []

    @model_validator(mode="after")
    def _increasing(self):
        for i in range(1, len(self.steps)):
            if self.steps[i].t_s <= self.steps[i - 1].t_s:
                raise field_error(f"steps.{i}.t_s", f"{self.steps[i].t_s:g} s must be after the previous "
                                                     f"step at {self.steps[i - 1].t_s:g} s")
        return self


class Segment(_Strict):
    """One part of a protocol: a patient condition or explicit references, for duration_s."""

    name: Annotated[str, Field(min_length=1)]
    duration_s: Duration
    condition: Condition | None = None
    """Patient segment: the virtual patient's parameter set."""
    references: ExplicitReferences | None = None
    """References segment: explicit set-points, no patient."""
    hr_bpm: HeartRate | None = None
    """Heart rate, bpm (patient segments; default: the condition's default_heart_rate_bpm)."""
    pump_speed_rpm: PumpSpeed | None = None
    """Blood-pump speed, rpm (default: the condition's; required in references segments)."""
    contractility: Contractility = 1.0
    """Factor on the condition's ESPVR (patient segments), − (limits.CONTRACTILITY_FACTOR)."""
    systemic_resistance: SystemicResistance = 1.0
    """Factor on the condition's systemic vascular resistance (patient segments), − (limits.SYSTEMIC_RESISTANCE_FACTOR)."""
    blood_volume_change_mL: VolumeChange = 0.0
    """Blood given (+) or withdrawn (−) relative to the condition, mL (closed-circulation conditions), reached at the
    segment's transition (a ramp: an infusion over ramp_s)."""
    transition: Literal["step", "ramp"] = "step"
    """How the segment's heart rate, pump speed and patient parameters are reached."""
    ramp_s: Offset | None = None
    """Ramp length, s (transition: ramp only), at most duration_s."""
    analysis: AnalysisWindow | None = None
    """Metrics window within the segment, or none."""

    @model_validator(mode="after")
    def _consistent(self):
        if (self.condition is None) == (self.references is None):
            raise field_error("condition", "a segment needs exactly one of condition (patient) or references")
        if self.references is not None:
            for name in ("hr_bpm", *PATIENT_INPUTS):
                if name in self.model_fields_set:
                    raise field_error(name, f"a references segment has no patient, so no {name}")
            if self.pump_speed_rpm is None:
                raise field_error("references", "a references segment needs pump_speed_rpm")
            late = [s.t_s for s in self.references.steps if s.t_s >= self.duration_s]
            if late:
                raise field_error("references.steps", f"a step at {late[0]:g} s is not within the segment's "
                                                       f"{self.duration_s:g} s")
        if self.blood_volume_change_mL != 0.0 and self.condition is not None and not self.condition.patient_set().closed:
            raise field_error("blood_volume_change_mL", f"condition '{self.condition.base}' has an open circulation "
                                                         "(fixed venous pressures): blood volume needs a closed one")
        if self.transition == "ramp":
            if self.ramp_s is None or not 0.0 < self.ramp_s <= self.duration_s:
                raise field_error("ramp_s", f"a ramp needs ramp_s in 0-{self.duration_s:g} s (the duration)")
        elif self.ramp_s is not None:
            raise field_error("ramp_s", "ramp_s only goes with transition: ramp")
        if self.analysis is not None and self.analysis.end_s > self.duration_s:
            raise field_error("analysis.end_s", f"{self.analysis.end_s:g} s is after the segment's end "
                                                 f"({self.duration_s:g} s)")
        return self


class Protocol(_Strict):
    """A validated experiment plan."""

    name: Annotated[str, Field(min_length=1)]
    description: str = ""
    rig: Literal["sota", "atraumatic"]
    """Rig design: state-of-the-art (gear pump) or atraumatic (pinch valve), thesis section 2.1."""
    controller: ControllerSettings = ControllerSettings()
    realism: RealismSettings = RealismSettings()
    segments: Annotated[list[Segment], Field(min_length=1)]

    @model_validator(mode="after")
    def _first_segment_steps(self):
        if self.segments[0].transition == "ramp":
            raise field_error("segments.0.transition", "the first segment has nothing to ramp from")
        seen: set[str] = set()  # a set: the check stays linear in the number of segments
        for i, segment in enumerate(self.segments):
            if segment.name in seen:
                raise field_error(f"segments.{i}.name", f"segment name '{segment.name}' is used twice")
            seen.add(segment.name)
        return self

    @property
    def duration_s(self) -> float:
        """Total length, s."""
        return math.fsum(s.duration_s for s in self.segments)


MAX_PROTOCOL_BYTES = 256 * 1024
"""Largest protocol text accepted, bytes of UTF-8 (the shipped protocols are under 1 kB; a 500-segment plan
is about 50 kB)."""
MAX_SEGMENTS = 500
"""Most segments a protocol may have (a day of 3-minute steps is 480)."""
MAX_NESTING_DEPTH = 16
"""Deepest nesting of YAML collections accepted (a protocol needs 5: segments, a segment, its patient set,
its overrides, a value)."""


class ProtocolError(ValueError):
    """A protocol file that cannot be used; str() is one line naming file, line, field and problem."""

    def __init__(self, path: str, problems: list[tuple[int | None, str, str]]):
        self.path = path
        self.problems = problems
        """(line or None, dotted field or '', message) per problem."""
        super().__init__("; ".join(f"{path}:{line}: {field}: {msg}" if field else f"{path}:{line}: {msg}"
                                   for line, field, msg in problems))


class ProtocolTooLarge(ProtocolError):
    """A protocol text over MAX_PROTOCOL_BYTES (the API answers 413)."""


def _node_line(root, loc) -> int | None:
    """1-based line of the deepest YAML node along loc (keys and list indices), from yaml.compose marks."""
    node, line = root, (root.start_mark.line + 1 if root is not None else None)
    for part in loc:
        if isinstance(node, yaml.MappingNode):
            match = next(((k, v) for k, v in node.value if isinstance(k, yaml.ScalarNode) and k.value == str(part)),
                         None)
            if match is None:
                break
            key, node = match
            line = key.start_mark.line + 1
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and part < len(node.value):
            node = node.value[part]
            line = node.start_mark.line + 1
        else:
            break
    return line


def _dotted(loc) -> str:
    """segments.0.hr_bpm -> segments[0].hr_bpm."""
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def _model_at(loc, model: type[BaseModel]) -> type[BaseModel] | None:
    """The pydantic model that holds the last part of loc (walking the field annotations from model)."""
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(part) if model is not None else None
        if field is None:
            return None
        candidates = [field.annotation]
        model = None
        while candidates:
            kind = candidates.pop()
            if isinstance(kind, type) and issubclass(kind, BaseModel):
                model = kind
                break
            candidates.extend(getattr(kind, "__args__", ()))
    return model


def _problem(root, error: dict, model: type[BaseModel]) -> tuple[int | None, str, str]:
    """(line, field, message) of one pydantic error of model."""
    loc = list(error["loc"])
    message = error["msg"]
    if error["type"] == "protocol_field":
        loc += [int(p) if p.isdigit() else p for p in error["ctx"]["field"].split(".")]
        message = error["ctx"]["message"]
    elif error["type"] == "extra_forbidden":
        holder = _model_at(loc, model)
        allowed = f" (allowed: {', '.join(holder.model_fields)})" if holder is not None else ""
        message = f"unknown field{allowed}"
    message = re.sub(r"^Value error, ", "", message)
    return _node_line(root, loc), _dotted(loc), message


def _check_structure(text: str, source: str, loader: type) -> None:
    """ProtocolError unless the YAML nests at most MAX_NESTING_DEPTH collections deep and has no alias.

    Walks the parser's events (a state machine, no recursion), so neither a deep nesting nor an alias
    bomb reaches the recursive composer or the validator.
    """
    depth = 0
    for event in yaml.parse(text, Loader=loader):
        if isinstance(event, yaml.AliasEvent):
            raise ProtocolError(source, [(event.start_mark.line + 1, "", "YAML aliases (*name) are not allowed in "
                                          "a protocol (write each value out)")])
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_NESTING_DEPTH:
                raise ProtocolError(source, [(event.start_mark.line + 1, "", f"the YAML nests more than "
                                              f"{MAX_NESTING_DEPTH} levels deep (allowed: at most "
                                              f"{MAX_NESTING_DEPTH})")])
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1


def parse_yaml_model(text: str, source: str, model: type[BaseModel], what: str, max_items: dict | None = None):
    """YAML text validated into a pydantic model; ProtocolError naming source, line and field otherwise.

    Bounded before any parse: at most MAX_PROTOCOL_BYTES of UTF-8 (ProtocolTooLarge), MAX_NESTING_DEPTH
    levels, no aliases; parsed once (libyaml when present), checked in linear time. max_items: top-level list
    field -> most entries (checked before validation). what names the document in messages ("a protocol").
    """
    size = len(text.encode("utf-8", "surrogatepass"))
    if size > MAX_PROTOCOL_BYTES:
        raise ProtocolTooLarge(source, [(None, "", f"{what} is {size} bytes of UTF-8 (allowed: at most "
                                         f"{MAX_PROTOCOL_BYTES})")])
    loader_class = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    try:
        _check_structure(text, source, loader_class)
        loader = loader_class(text)
        try:
            root = loader.get_single_node()
            data = None if root is None else loader.construct_document(root)
        finally:
            loader.dispose()
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise ProtocolError(source, [(mark.line + 1 if mark else None, "", f"invalid YAML: {problem}")]) from None
    if not isinstance(data, dict):
        raise ProtocolError(source, [(1, "", f"{what} is a mapping of fields ({', '.join(model.model_fields)})")])
    for name, most in (max_items or {}).items():
        items = data.get(name)
        if isinstance(items, list) and len(items) > most:
            raise ProtocolError(source, [(_node_line(root, [name]), name, f"{len(items)} {name} "
                                          f"(allowed: at most {most})")])
    try:
        return model.model_validate(data)
    except ValidationError as error:
        raise ProtocolError(source, [_problem(root, e, model) for e in error.errors()]) from None


def parse_protocol(text: str, source: str = "<protocol>") -> Protocol:
    """Validate protocol YAML text (parse_yaml_model, at most MAX_SEGMENTS segments); ProtocolError naming source,
    line and field otherwise."""
    return parse_yaml_model(text, source, Protocol, "the protocol", {"segments": MAX_SEGMENTS})


def load_protocol(path: str | Path) -> Protocol:
    """Read and validate a protocol file; ProtocolError (file, line, field, allowed range) if it is bad."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ProtocolError(str(path), [(None, "", f"cannot read ({error.strerror})")]) from None
    return parse_protocol(text, str(path))


class SetPoints(NamedTuple):
    """What the engine applies at time t of a protocol."""

    segment_index: int
    segment_name: str
    t_segment_s: float
    """Time since the segment started, s."""
    hr_bpm: float | None
    """Heart rate, bpm; None in a references segment (no patient)."""
    pump_speed_rpm: float
    patient_set: PatientSet | None
    """The segment's patient set (model kind, initial state); None in a references segment."""
    patient_params: tuple | None
    """SI kernel parameters of the patient's condition (PatientParams or SimaanParams), ramped, before the factors
    below; None without a patient."""
    contractility: float
    """Factor on the ESPVR, −, ramped (patient_params.modulated applies it)."""
    systemic_resistance: float
    """Factor on R_s, −, ramped."""
    blood_volume_change_mL: float
    """Blood given (+) or withdrawn (−) relative to the condition, mL, ramped."""
    references_abs_Pa_m: tuple[float, float, float] | None
    """Explicit (p_LV, p_AO in Pa absolute, h_AO in m), or None when the patient gives w."""
    in_analysis: bool
    """True inside the segment's analysis window."""


class _ResolvedSegment(NamedTuple):
    start_s: float
    segment: Segment
    patient_set: PatientSet | None
    patient_params: tuple | None
    pump_speed_rpm: float
    hr_bpm: float | None
    reference_times_s: tuple[float, ...]
    reference_values: tuple[tuple[float, float, float], ...]


def _reference_table(refs: ExplicitReferences) -> tuple[tuple[float, ...], tuple[tuple[float, float, float], ...]]:
    """Times and (p_LV abs Pa, p_AO abs Pa, h_AO m) from 0 through each step, the unchanged values held."""
    current = (refs.initial.p_lv_mmHg, refs.initial.p_ao_mmHg, refs.initial.h_ao_mm)
    times, values = [0.0], [current]
    for step in refs.steps:
        current = tuple(old if new is None else new
                        for old, new in zip(current, (step.p_lv_mmHg, step.p_ao_mmHg, step.h_ao_mm)))
        times.append(step.t_s)
        values.append(current)
    si = tuple((gauge_mmhg_to_abs_pa(p_lv), gauge_mmhg_to_abs_pa(p_ao), mm_to_m(h)) for p_lv, p_ao, h in values)
    return tuple(times), si


def _lerp(a: float, b: float, f: float) -> float:
    return a + (b - a) * f


class Schedule:
    """A protocol expanded once into segment start times and resolved set-points; query with at(t)."""

    def __init__(self, protocol: Protocol):
        self.protocol = protocol
        self._segments: list[_ResolvedSegment] = []
        start = 0.0
        for segment in protocol.segments:
            patient = segment.condition.patient_set() if segment.condition is not None else None
            speed = segment.pump_speed_rpm if segment.pump_speed_rpm is not None else patient.default_pump_speed_rpm
            hr = segment.hr_bpm if segment.hr_bpm is not None or patient is None else patient.default_heart_rate_bpm
            times, values = _reference_table(segment.references) if segment.references is not None else ((), ())
            self._segments.append(_ResolvedSegment(start, segment, patient,
                                                   patient.kernel_params() if patient is not None else None,
                                                   speed, hr, times, values))
            start += segment.duration_s
        self.duration_s = start
        self._starts = [s.start_s for s in self._segments]

    def segment_index(self, t_s: float) -> int:
        """Index of the segment running at t (the last one at and after the end)."""
        return max(0, bisect.bisect_right(self._starts, t_s + TIME_TOLERANCE_S) - 1)

    def ramping(self, t_s: float) -> bool:
        """True while a ramp changes the set-points at t (query every step then)."""
        resolved = self._segments[self.segment_index(t_s)]
        segment = resolved.segment
        return segment.transition == "ramp" and t_s - resolved.start_s < segment.ramp_s

    @property
    def breakpoints_s(self) -> tuple[float, ...]:
        """Sorted times where set-points step or a ramp starts or ends; constant in between unless ramping."""
        times = {0.0, self.duration_s}
        for resolved in self._segments:
            segment = resolved.segment
            times.add(resolved.start_s)
            times.update(resolved.start_s + t for t in resolved.reference_times_s)
            if segment.transition == "ramp":
                times.add(resolved.start_s + segment.ramp_s)
            if segment.analysis is not None:
                times.update((resolved.start_s + segment.analysis.start_s, resolved.start_s + segment.analysis.end_s))
        return tuple(sorted(times))

    def analysis_windows_s(self) -> list[tuple[str, float, float]]:
        """(segment name, start, end) of every analysis window, in protocol time, s."""
        return [(r.segment.name, r.start_s + r.segment.analysis.start_s, r.start_s + r.segment.analysis.end_s)
                for r in self._segments if r.segment.analysis is not None]

    def at(self, t_s: float) -> SetPoints:
        """Set-points at protocol time t, s."""
        index = self.segment_index(t_s)
        current = self._segments[index]
        segment = current.segment
        local = t_s - current.start_s
        hr, speed, params = current.hr_bpm, current.pump_speed_rpm, current.patient_params
        contractility, resistance, volume = segment.contractility, segment.systemic_resistance, segment.blood_volume_change_mL
        if index > 0 and segment.transition == "ramp" and local < segment.ramp_s:
            previous = self._segments[index - 1]
            f = max(0.0, local / segment.ramp_s)
            speed = _lerp(previous.pump_speed_rpm, speed, f)
            contractility = _lerp(previous.segment.contractility, contractility, f)
            resistance = _lerp(previous.segment.systemic_resistance, resistance, f)
            volume = _lerp(previous.segment.blood_volume_change_mL, volume, f)
            if hr is not None and previous.hr_bpm is not None:
                hr = _lerp(previous.hr_bpm, hr, f)
            if params is not None and type(previous.patient_params) is type(params):
                params = type(params)(*(_lerp(a, b, f) for a, b in zip(previous.patient_params, params)))
        references = None
        if current.reference_times_s:
            k = bisect.bisect_right(current.reference_times_s, local + TIME_TOLERANCE_S) - 1
            references = current.reference_values[max(k, 0)]
        window = segment.analysis
        in_analysis = (window is not None
                       and window.start_s - TIME_TOLERANCE_S <= local < window.end_s - TIME_TOLERANCE_S)
        return SetPoints(index, segment.name, local, hr, speed, current.patient_set, params, contractility, resistance,
                         volume, references, in_analysis)
