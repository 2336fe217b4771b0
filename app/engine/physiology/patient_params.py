"""Patient parameter sets as validated data: load, check, override, convert to the kernels' NamedTuples.

The sets ship as YAML in `app/engine/physiology/data/patients/` (partial, full: the Colacino-type patient of
PATIENT.md §1-§2 re-fitted to MODEL.md §4; simaan2009: PATIENT.md §3). Fields carry clinical units in
their names (mmHg gauge, mL, s, bpm, rpm) and a physically plausible range; the conversion to SI
goes through `app.units` once, in `PatientSet.kernel_params`.
"""

import functools
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal, Union

import annotated_types
import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticUndefined

from app.engine.physiology import patient, simaan
from app.engine.limits import HEART_RATE_BPM, PUMP_SPEED_RPM
from app.engine.physiology.patient import PatientParams
from app.engine.physiology.simaan import SimaanParams
from app.units import M3_PER_ML, bpm_to_cycle_s, ml_to_m3, mmhg_to_pa

CONDITION_NAMES = ("healthy", "hf-partial", "hf-full", "severe-hf", "exercise", "hypovolemia", "hypertension",
                   "recovery")
"""The condition library: validated patient sets with a description, sources and targets each."""
CONDITION_ALIASES = {"partial": "hf-partial", "full": "hf-full"}
"""Older names of the thesis's two conditions (section 2.2.1), kept for protocols and scripts."""
PATIENT_SET_NAMES = CONDITION_NAMES + tuple(CONDITION_ALIASES) + ("simaan2009",)
"""Every name `load_patient_set` accepts: conditions, their aliases, the Simaan 2009 cross-check."""

TARGET_QUANTITIES = ("mean_p_la_mmHg", "mean_p_ao_mmHg", "p_lv_max_mmHg", "p_lv_min_mmHg", "p_ao_max_mmHg",
                     "p_ao_min_mmHg", "mean_q_pump_L_min", "min_q_pump_L_min", "cardiac_output_L_min",
                     "mean_q_aortic_valve_L_min", "aortic_valve_open_beats", "suction_beats", "mean_p_ra_mmHg",
                     "dp_lv_max_mmHg_s", "dp_lv_min_mmHg_s", "lag_lv_rmse_mmHg", "lag_lv_max_mmHg",
                     "lag_ao_rmse_mmHg", "lag_ao_max_mmHg")
"""What a condition's target may name: keys of `heart_sim.summary_clinical` (clinical units)."""

_DATA_PACKAGE = "app.engine.physiology"
_DATA_DIR = ("data", "patients")


def _in(low: float, high: float, doc: str, default=PydanticUndefined):
    """A float field with the closed allowed range [low, high], a description (unit in the field name), a default."""
    return Field(default, ge=low, le=high, description=doc)


def _elastance(x_mmHg_per_mL: float) -> float:
    """mmHg/mL (also mmHg·s/mL, mmHg·s²/mL) -> Pa/m³ (Pa·s/m³, Pa·s²/m³)."""
    return mmhg_to_pa(x_mmHg_per_mL) / M3_PER_ML


def _compliance(x_mL_per_mmHg: float) -> float:
    """mL/mmHg -> m³/Pa."""
    return ml_to_m3(x_mL_per_mmHg) / mmhg_to_pa(1.0)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ColacinoParameters(_Strict):
    """Colacino-type left heart, PATIENT.md §1 (equations) and §2 (starting values), clinical units."""

    model: Literal["colacino2008"]
    p0_mmHg: float = _in(-20.0, 20.0, "pressure offset P0 of eq. (2.1)")
    edpvr_a_mmHg: float = _in(0.01, 10.0, "EDPVR scale A")
    edpvr_k_per_mL: float = _in(1e-4, 0.1, "EDPVR stiffness k")
    v_d0_mL: float = _in(0.0, 200.0, "EDPVR reference volume V_d0")
    p_peak_mmHg: float = _in(0.0, 250.0, "peak pressure of the nonlinear ESPVR (thesis 2.2.1)")
    v_s0_mL: float = _in(0.0, 300.0, "ESPVR zero-pressure volume V_s0")
    v_pk_mL: float = _in(10.0, 500.0, "ESPVR peak volume V_pk (> V_s0)")
    t_max_ref_s: float = _in(0.05, 0.6, "time to peak activation T_max at the reference heart rate")
    relaxation_exponent: float = _in(4.0, 40.0, "m2 of the double Hill's relaxation (Stergiopulos 1996: 21.9)",
                                      patient.STERGIOPULOS_RELAXATION_EXPONENT)
    hr_ref_bpm: float = _in(30.0, 220.0, "reference heart rate of T_max and the atrial duration")
    timing_exponent: float = _in(0.0, 1.0, "β of T_max = T_max,ref (t_c/t_c,ref)^β")
    atrial_duration_ref_s: float = _in(0.02, 0.4, "atrial raised-cosine length at the reference heart rate")
    e_a_min_mmHg_per_mL: float = _in(0.01, 2.0, "relaxed LA elastance")
    e_a_max_mmHg_per_mL: float = _in(0.01, 5.0, "peak LA elastance (>= relaxed)")
    v_a0_mL: float = _in(0.0, 100.0, "LA unstressed volume")
    r_mv_mmHg_s_per_mL: float = _in(1e-4, 0.5, "mitral resistance")
    l_mv_mmHg_s2_per_mL: float = _in(1e-6, 0.01, "mitral inertance")
    r_av_mmHg_s_per_mL: float = _in(1e-4, 0.5, "aortic-valve resistance")
    l_av_mmHg_s2_per_mL: float = _in(1e-6, 0.01, "aortic-valve inertance")
    p_pv_mmHg: float = _in(0.0, 50.0, "pulmonary venous (preload) pressure")
    r_pv_mmHg_s_per_mL: float = _in(1e-3, 1.0, "pulmonary venous resistance")
    r_c_mmHg_s_per_mL: float = _in(0.0, 0.5, "characteristic aortic resistance (0: two-element windkessel)")
    c_a_mL_per_mmHg: float = _in(0.1, 10.0, "arterial compliance")
    r_s_mmHg_s_per_mL: float = _in(0.2, 5.0, "systemic resistance")
    p_ra_mmHg: float = _in(0.0, 30.0, "right atrial pressure (outflow boundary of the open circulation)")
    circulation: Literal["open", "closed"] = "open"
    """open: fixed P_pv and P_RA (PATIENT.md §1); closed: finite blood volume (patient.py docstring)."""
    c_sv_mL_per_mmHg: float = _in(5.0, 200.0, "systemic venous compliance (closed circulation)", 111.0)
    c_pv_mL_per_mmHg: float = _in(1.0, 50.0, "pulmonary compliance (closed circulation)", 31.9)
    rh_gain_mL_s_per_mmHg: float = _in(0.5, 100.0, "right-heart Starling gain (closed circulation)", 7.7)
    rh_threshold_mmHg: float = _in(-10.0, 20.0, "right-heart output threshold (closed circulation)", 0.0)
    suction_alpha_s_per_mL: float = _in(0.0, 20.0, "suction gain α of R_k = α (x̄ − P_LV) (Simaan 2009: 3.5)",
                                   3.5)
    suction_threshold_mmHg: float = _in(-10.0, 10.0, "suction threshold x̄ on the LV pressure (Simaan 2009: 1)",
                                   1.0)
    initial_v_lv_mL: float = _in(20.0, 500.0, "LV volume at t = 0")
    initial_v_la_mL: float = _in(5.0, 300.0, "LA volume at t = 0")
    initial_p_a_mmHg: float = _in(0.0, 200.0, "arterial pressure at t = 0")
    initial_v_sv_mL: float = _in(0.0, 3000.0, "stressed systemic venous volume at t = 0 (closed circulation)", 0.0)
    initial_v_pv_mL: float = _in(0.0, 1500.0, "stressed pulmonary volume at t = 0 (closed circulation)", 0.0)

    @model_validator(mode="after")
    def _ordered(self):
        if self.v_pk_mL <= self.v_s0_mL:
            raise ValueError(f"v_pk_mL {self.v_pk_mL:g} must exceed v_s0_mL {self.v_s0_mL:g}")
        if self.e_a_max_mmHg_per_mL < self.e_a_min_mmHg_per_mL:
            raise ValueError(f"e_a_max_mmHg_per_mL {self.e_a_max_mmHg_per_mL:g} must be at least "
                             f"e_a_min_mmHg_per_mL {self.e_a_min_mmHg_per_mL:g}")
        return self

    def kernel_params(self) -> PatientParams:
        """SI NamedTuple for `patient.patient_step`."""
        return PatientParams(
            p0_Pa=mmhg_to_pa(self.p0_mmHg),
            edpvr_a_Pa=mmhg_to_pa(self.edpvr_a_mmHg),
            edpvr_k_per_m3=self.edpvr_k_per_mL / M3_PER_ML,
            v_d0_m3=ml_to_m3(self.v_d0_mL),
            p_peak_Pa=mmhg_to_pa(self.p_peak_mmHg),
            v_s0_m3=ml_to_m3(self.v_s0_mL),
            v_pk_m3=ml_to_m3(self.v_pk_mL),
            t_max_ref_s=self.t_max_ref_s,
            relaxation_exponent=self.relaxation_exponent,
            activation_peak=patient.double_hill_peak(self.relaxation_exponent),
            t_c_ref_s=bpm_to_cycle_s(self.hr_ref_bpm),
            timing_exponent=self.timing_exponent,
            atrial_duration_ref_s=self.atrial_duration_ref_s,
            e_a_min_Pa_per_m3=_elastance(self.e_a_min_mmHg_per_mL),
            e_a_max_Pa_per_m3=_elastance(self.e_a_max_mmHg_per_mL),
            v_a0_m3=ml_to_m3(self.v_a0_mL),
            r_mv_Pa_s_per_m3=_elastance(self.r_mv_mmHg_s_per_mL),
            l_mv_Pa_s2_per_m3=_elastance(self.l_mv_mmHg_s2_per_mL),
            r_av_Pa_s_per_m3=_elastance(self.r_av_mmHg_s_per_mL),
            l_av_Pa_s2_per_m3=_elastance(self.l_av_mmHg_s2_per_mL),
            p_pv_Pa=mmhg_to_pa(self.p_pv_mmHg),
            r_pv_Pa_s_per_m3=_elastance(self.r_pv_mmHg_s_per_mL),
            r_c_Pa_s_per_m3=_elastance(self.r_c_mmHg_s_per_mL),
            c_a_m3_per_Pa=_compliance(self.c_a_mL_per_mmHg),
            r_s_Pa_s_per_m3=_elastance(self.r_s_mmHg_s_per_mL),
            p_ra_Pa=mmhg_to_pa(self.p_ra_mmHg),
            closed_circulation=1.0 if self.circulation == "closed" else 0.0,
            c_sv_m3_per_Pa=_compliance(self.c_sv_mL_per_mmHg),
            c_pv_m3_per_Pa=_compliance(self.c_pv_mL_per_mmHg),
            rh_gain_m3_s_per_Pa=_compliance(self.rh_gain_mL_s_per_mmHg),
            rh_threshold_Pa=mmhg_to_pa(self.rh_threshold_mmHg),
            suction_alpha_s_per_m3=self.suction_alpha_s_per_mL / M3_PER_ML,
            suction_threshold_Pa=mmhg_to_pa(self.suction_threshold_mmHg),
        )

    def initial_state(self) -> np.ndarray:
        """State array for `patient.patient_step` (start of a beat, valves closed, no pump flow)."""
        closed = self.circulation == "closed"
        return patient.initial_state(ml_to_m3(self.initial_v_lv_mL), ml_to_m3(self.initial_v_la_mL),
                                     mmhg_to_pa(self.initial_p_a_mmHg),
                                     v_sv_m3=ml_to_m3(self.initial_v_sv_mL) if closed else 0.0,
                                     v_pv_m3=ml_to_m3(self.initial_v_pv_mL) if closed else 0.0)


class SimaanParameters(_Strict):
    """Simaan et al. 2009 Table I and initial state (PATIENT.md §3), clinical units."""

    model: Literal["simaan2009"]
    r_s_mmHg_s_per_mL: float = _in(0.2, 5.0, "systemic vascular resistance")
    r_m_mmHg_s_per_mL: float = _in(1e-4, 0.5, "mitral valve resistance")
    r_a_mmHg_s_per_mL: float = _in(1e-4, 0.5, "aortic valve resistance")
    r_c_mmHg_s_per_mL: float = _in(1e-3, 0.5, "characteristic resistance")
    c_r_mL_per_mmHg: float = _in(0.1, 20.0, "left atrial compliance")
    c_s_mL_per_mmHg: float = _in(0.1, 10.0, "systemic compliance")
    c_a_mL_per_mmHg: float = _in(0.01, 10.0, "aortic compliance")
    l_s_mmHg_s2_per_mL: float = _in(1e-5, 0.01, "aortic inertance")
    v0_mL: float = _in(0.0, 100.0, "LV reference volume")
    e_max_mmHg_per_mL: float = _in(0.1, 10.0, "end-systolic elastance")
    e_min_mmHg_per_mL: float = _in(0.01, 1.0, "diastolic elastance")
    t_max_offset_s: float = _in(0.0, 0.5, "T_max = offset + slope t_c: offset")
    t_max_slope: float = _in(0.0, 0.5, "T_max = offset + slope t_c: slope")
    initial_v_lv_mL: float = _in(20.0, 500.0, "LV volume at t = 0")
    initial_p_la_mmHg: float = _in(0.0, 50.0, "LA pressure at t = 0")
    initial_p_s_mmHg: float = _in(0.0, 200.0, "systemic pressure at t = 0")
    initial_p_ao_mmHg: float = _in(0.0, 200.0, "aortic pressure at t = 0")
    initial_q_t_mL_s: float = _in(-500.0, 500.0, "systemic flow at t = 0")

    def kernel_params(self) -> SimaanParams:
        """SI NamedTuple for `simaan.simaan_step`."""
        return SimaanParams(
            r_s_Pa_s_per_m3=_elastance(self.r_s_mmHg_s_per_mL),
            r_m_Pa_s_per_m3=_elastance(self.r_m_mmHg_s_per_mL),
            r_a_Pa_s_per_m3=_elastance(self.r_a_mmHg_s_per_mL),
            r_c_Pa_s_per_m3=_elastance(self.r_c_mmHg_s_per_mL),
            c_r_m3_per_Pa=_compliance(self.c_r_mL_per_mmHg),
            c_s_m3_per_Pa=_compliance(self.c_s_mL_per_mmHg),
            c_a_m3_per_Pa=_compliance(self.c_a_mL_per_mmHg),
            l_s_Pa_s2_per_m3=_elastance(self.l_s_mmHg_s2_per_mL),
            v0_m3=ml_to_m3(self.v0_mL),
            e_max_Pa_per_m3=_elastance(self.e_max_mmHg_per_mL),
            e_min_Pa_per_m3=_elastance(self.e_min_mmHg_per_mL),
            t_max_offset_s=self.t_max_offset_s,
            t_max_slope=self.t_max_slope,
        )

    def initial_state(self) -> np.ndarray:
        """State array for `simaan.simaan_step`."""
        return simaan.initial_state(ml_to_m3(self.initial_v_lv_mL), mmhg_to_pa(self.initial_p_la_mmHg),
                                    mmhg_to_pa(self.initial_p_s_mmHg), mmhg_to_pa(self.initial_p_ao_mmHg),
                                    ml_to_m3(self.initial_q_t_mL_s))


class Target(_Strict):
    """What a condition must reach: low <= quantity <= high over the summary window, with its source.

    Evaluated at the condition's default heart rate and pump speed unless speed_rpm / hr_bpm say otherwise.
    """

    quantity: Literal[TARGET_QUANTITIES]
    low: float
    high: float
    source: str = Field(min_length=1)
    binding: bool = True
    """False: the model may miss it, and the file says by how much and why (issue 13 item 1: the HeartMate 3
    fit cannot meet the thesis's pump flow together with the pressures; the pressures come first)."""
    speed_rpm: float | None = _in(PUMP_SPEED_RPM.low, PUMP_SPEED_RPM.high, "pump speed of this target", None)
    hr_bpm: float | None = _in(HEART_RATE_BPM.low, HEART_RATE_BPM.high, "heart rate of this target", None)

    @model_validator(mode="after")
    def _ordered(self):
        if self.high < self.low:
            raise ValueError(f"high {self.high:g} must be at least low {self.low:g}")
        return self


class PatientSet(_Strict):
    """A named patient condition: model parameters, default pump speed and heart rate, sources, targets."""

    name: str
    description: str
    default_pump_speed_rpm: float = _in(PUMP_SPEED_RPM.low, PUMP_SPEED_RPM.high,
                                        "HeartMate 3 speed of this condition (thesis 2.2.1)")
    default_heart_rate_bpm: float = _in(HEART_RATE_BPM.low, HEART_RATE_BPM.high,
                                        "heart rate of this condition (thesis 2.2.1: 91 bpm)", 91.0)
    pump: bool = True
    """False: no blood pump implanted (Q_p = 0 whatever the speed), e.g. the healthy heart."""
    sources: list[str] = []
    """Where the values and targets come from (thesis sections, papers)."""
    targets: list[Target] = []
    """What the condition reaches in `hmcl simulate` (tests check each)."""
    base: str | None = None
    """Condition whose parameters this one starts from; its own `parameters` replace some of them."""
    parameters: Annotated[Union[ColacinoParameters, SimaanParameters], Field(discriminator="model")]

    @property
    def model(self) -> str:
        """Which kernel runs this set: 'colacino2008' (`patient`) or 'simaan2009' (`simaan`)."""
        return self.parameters.model

    def kernel_params(self) -> Union[PatientParams, SimaanParams]:
        """SI NamedTuple for the set's kernel."""
        return self.parameters.kernel_params()

    @property
    def closed(self) -> bool:
        """Whether the set's circulation is closed (a finite blood volume, which `patient.infuse` may change)."""
        return getattr(self.parameters, "circulation", "open") == "closed"

    def initial_state(self) -> np.ndarray:
        """Fresh state array for the set's kernel."""
        return self.parameters.initial_state()


def _field_range(model_cls, field: str):
    """(ge, le) of a field, or None."""
    info = model_cls.model_fields.get(field)
    if info is None:
        return None
    low = next((m.ge for m in info.metadata if isinstance(m, annotated_types.Ge)), None)
    high = next((m.le for m in info.metadata if isinstance(m, annotated_types.Le)), None)
    return None if low is None or high is None else (low, high)


def _describe(error: ValidationError, source: str, model_name: str | None) -> str:
    """One line naming the file, the first bad field, its value and its allowed range."""
    first = error.errors()[0]
    fields = [str(part) for part in first["loc"] if isinstance(part, str)]
    field = fields[-1] if fields else "(file)"
    owner = {"colacino2008": ColacinoParameters, "simaan2009": SimaanParameters}.get(model_name, PatientSet)
    allowed = _field_range(owner, field) or _field_range(PatientSet, field)
    if first["type"] == "extra_forbidden":
        names = sorted(set(owner.model_fields) | set(PatientSet.model_fields))
        return f"{source}: unknown field '{field}' (allowed fields: {', '.join(names)})"
    value = first.get("input")
    if first["type"] == "missing":
        span = f" (allowed range {allowed[0]:g}-{allowed[1]:g})" if allowed is not None else ""
        return f"{source}: required field '{field}' is missing{span}"
    if allowed is not None and first["type"] in ("greater_than_equal", "less_than_equal"):
        return f"{source}: {field} = {value:g} is outside the allowed range {allowed[0]:g}-{allowed[1]:g}"
    if allowed is not None:
        return f"{source}: {field} = {value!r} is not a number in the allowed range {allowed[0]:g}-{allowed[1]:g}"
    return f"{source}: {field}: {first['msg']}"


def _shipped_data(name: str):
    """The parsed YAML of a shipped set (name or alias)."""
    file_name = f"{CONDITION_ALIASES.get(name, name)}.yaml"
    return yaml.safe_load(resources.files(_DATA_PACKAGE).joinpath(*_DATA_DIR, file_name).read_text()), file_name


def _with_base(data: dict, source: str) -> dict:
    """data with `base: NAME` resolved: the base condition's parameters, then the file's own on top."""
    base = data.get("base")
    if base is None:
        return data
    if base not in CONDITION_NAMES:
        raise ValueError(f"{source}: base '{base}' is not a condition (allowed: {', '.join(CONDITION_NAMES)})")
    base_data, _ = _shipped_data(base)
    own = data.get("parameters") or {}
    if not isinstance(own, dict):
        raise ValueError(f"{source}: parameters: expected a mapping of parameter fields")
    return {**data, "parameters": {**base_data["parameters"], **own}}


def _validate(data, source: str) -> PatientSet:
    """PatientSet from a mapping, or ValueError with a one-line message naming source and field."""
    if not isinstance(data, dict):
        raise ValueError(f"{source}: expected a mapping of patient-set fields, got {type(data).__name__}")
    data = _with_base(data, source)
    params = data.get("parameters")
    model_name = params.get("model") if isinstance(params, dict) else None
    try:
        return PatientSet.model_validate(data)
    except ValidationError as error:
        raise ValueError(_describe(error, source, model_name)) from None


def load_patient_file(path: str | Path) -> PatientSet:
    """Load and validate a patient-set YAML file; ValueError (one line, naming file and field) if malformed."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f"{path}: cannot read patient parameter file ({type(error).__name__})") from None
    return _validate(data, str(path))


@functools.lru_cache(maxsize=None)
def load_patient_set(name: str) -> PatientSet:
    """One of the shipped sets, by name or alias (PATIENT_SET_NAMES); each file is read and validated once per
    process (the sets are frozen models; parsing the YAML cost ~30 ms a set, more than a pre-flight's 60 s of
    simulation)."""
    if name not in PATIENT_SET_NAMES:
        raise ValueError(f"patient set '{name}' is unknown (allowed: {', '.join(PATIENT_SET_NAMES)})")
    data, file_name = _shipped_data(name)
    return _validate(data, file_name)


def patient_set_with_overrides(base: str, overrides: dict) -> PatientSet:
    """The shipped set `base` with some fields replaced (flat keys: PatientSet or model parameter fields).

    Unknown or out-of-range fields raise ValueError whose message names the field and the allowed range.
    """
    base_set = load_patient_set(base)
    data = base_set.model_dump()
    param_fields = set(type(base_set.parameters).model_fields) - {"model"}
    top_fields = set(PatientSet.model_fields) - {"parameters", "name"}
    for key, value in overrides.items():
        if key in param_fields:
            data["parameters"][key] = value
        elif key in top_fields:
            data[key] = value
        else:
            allowed = ", ".join(sorted(param_fields | top_fields))
            raise ValueError(f"{base}: unknown patient parameter '{key}' (allowed: {allowed})")
    return _validate(data, f"{base} with overrides")



_ESPVR_FIELD = {patient.PatientParams: "p_peak_Pa", simaan.SimaanParams: "e_max_Pa_per_m3"}
"""The kernel parameter a contractility factor scales, per patient model (the ESPVR's peak pressure; E_max)."""


def modulated(params, contractility: float, systemic_resistance: float):
    """Kernel parameters (PatientParams or SimaanParams) with the ESPVR scaled by contractility and the systemic
    resistance R_s by systemic_resistance (limits.CONTRACTILITY_FACTOR, SYSTEMIC_RESISTANCE_FACTOR; 1 = as is)."""
    espvr = _ESPVR_FIELD[type(params)]
    return params._replace(**{espvr: getattr(params, espvr) * contractility,
                              "r_s_Pa_s_per_m3": params.r_s_Pa_s_per_m3 * systemic_resistance})
