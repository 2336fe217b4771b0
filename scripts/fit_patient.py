"""Re-fit the shared Colacino-patient parameters of partial.yaml / full.yaml (PATIENT.md §2, MODEL.md §4).

Least squares on the steady state at 91 bpm with the HeartMate 3 at the conditions' speeds (4450 /
5450 rpm): towards the thesis's measured waveforms (section 3.2.2: partial LV 91.2/8.5, AO 91.9/71.5;
full LV 48.3/10.7, AO 78.2/76.3 mmHg), a mean LA pressure of 12.5 mmHg (middle of the issue's band,
MODEL.md §4: 13) and the pump flows / cardiac output of MODEL.md §4 (2.3 / 4.6 L/min, CO 4.6 L/min).
Both conditions share every parameter except the ESPVR peak pressure (thesis 2.2.1). Prints the
fitted values; they are copied by hand into the YAML files (which ship only the numbers).

    python3 scripts/fit_patient.py
"""

import numpy as np
from scipy.optimize import least_squares

from app.engine.physiology.heart_sim import simulate, summarize
from app.engine.physiology.patient_params import patient_set_with_overrides
from app.units import m3s_to_lmin, pa_to_mmhg

FITTED = {  # field: search bounds
    "r_s_mmHg_s_per_mL": (0.5, 1.5), "c_a_mL_per_mmHg": (0.8, 5.0), "p_pv_mmHg": (8.0, 25.0),
    "r_pv_mmHg_s_per_mL": (0.01, 0.3), "v_s0_mL": (0.0, 100.0), "v_pk_mL": (150.0, 350.0),
    "t_max_ref_s": (0.18, 0.3), "edpvr_k_per_mL": (0.005, 0.03), "r_c_mmHg_s_per_mL": (0.01, 0.1),
}
TARGETS = {  # condition: (LV max, LV min, AO max, AO min, mean LA) mmHg, (pump flow, CO) L/min
    "partial": ((91.2, 8.5, 91.9, 71.5, 12.5), (2.3, 4.6)),
    "full": ((48.3, 10.7, 78.2, 76.3, 12.5), (4.6, 4.6)),
}
FLOW_WEIGHT_MMHG_PER_L_MIN = 10.0
"""1 L/min of flow error counts as much as 10 mmHg of pressure error."""


def hemodynamics(condition, values):
    """Pressures (mmHg) and flows (L/min) of the target table at the given fitted values."""
    s = summarize(simulate(patient_set_with_overrides(condition, {k: float(v) for k, v in zip(FITTED, values)}), 91.0, 25.0))
    pressures = [pa_to_mmhg(v) for v in (s.p_lv_max_Pa, s.p_lv_min_Pa, s.p_ao_max_Pa, s.p_ao_min_Pa,
                                         s.mean_p_la_Pa)]
    flows = [m3s_to_lmin(s.mean_q_pump_m3_s), m3s_to_lmin(s.cardiac_output_m3_s)]
    return np.array(pressures), np.array(flows)


def residuals(values):
    out = []
    for condition, (p_target, q_target) in TARGETS.items():
        p, q = hemodynamics(condition, values)
        out.extend(p - np.array(p_target))
        out.extend(FLOW_WEIGHT_MMHG_PER_L_MIN * (q - np.array(q_target)))
    return np.array(out)


def main():
    start = patient_set_with_overrides("partial", {}).parameters
    x0 = np.array([getattr(start, name) for name in FITTED])
    bounds = np.array(list(FITTED.values())).T
    fit = least_squares(residuals, x0, bounds=bounds, x_scale=np.abs(x0), diff_step=1e-3, max_nfev=200)
    for name, value in zip(FITTED, fit.x):
        print(f"{name}: {value:.4g}")
    for condition in TARGETS:
        p, q = hemodynamics(condition, fit.x)
        print(condition, "LV max/min, AO max/min, LA:", np.round(p, 1), "Qp, CO:", np.round(q, 2))


if __name__ == "__main__":
    main()
