# Colacino-type virtual patient (thesis eq. 2.1, section 2.2.1), structure of
# /work/shared/spec/PATIENT.md §1. Starting values: PATIENT.md §2. Re-fitted here (scripts/fit_patient.py,
# least squares at 91 bpm with the HeartMate 3 of Table 2.2 at 4450 / 5450 rpm) towards the thesis's
# measured waveforms (section 3.2.2: partial LV 91.2/8.5, AO 91.9/71.5; full LV 48.3/10.7, AO 78.2/76.3 mmHg)
# and MODEL.md §4 (mean LAP 13, pump flow 2.3 / 4.6 L/min, CO 4.6 L/min). Re-fitted fields are marked "fit";
# partial and full share every value except the ESPVR peak pressure and the pump speed (thesis 2.2.1).
# Fit result at 91 bpm: partial LV 91.9/7.8, AO 91.7/71.6, LAP 10.2 mmHg, pump 2.46, CO 4.90 L/min;
# full LV 46.6/8.8, AO 81.7/80.1, LAP 10.2 mmHg, pump = CO 4.95 L/min (the Boës pump fit delivers more
# flow than the thesis's pump, PATIENT.md §2 "Known tension").
name: partial
description: "Partial support (thesis 2.2.1): ESPVR peak 92.5 mmHg, HeartMate 3 at 4450 rpm, aortic valve opens every beat"
default_pump_speed_rpm: 4450
parameters:
  model: colacino2008
  p0_mmHg: 0.0
  edpvr_a_mmHg: 0.35
  edpvr_k_per_mL: 0.01146          # fit (PATIENT.md: 0.01284)
  v_d0_mL: 0.0
  p_peak_mmHg: 92.5                 # thesis 2.2.1
  v_s0_mL: 100.0                   # fit (PATIENT.md: 20), at its search bound
  v_pk_mL: 350.0                   # fit (PATIENT.md: 252.2), at its search bound
  t_max_ref_s: 0.18                # fit (PATIENT.md: 0.2057), at its search bound
  hr_ref_bpm: 91.0                 # thesis heart rate
  timing_exponent: 0.5             # T_max, d_A ~ sqrt(t_c) (patient.py docstring)
  atrial_duration_ref_s: 0.16      # PATIENT.md §1
  e_a_min_mmHg_per_mL: 0.15
  e_a_max_mmHg_per_mL: 0.30
  v_a0_mL: 4.0
  r_mv_mmHg_s_per_mL: 0.005
  l_mv_mmHg_s2_per_mL: 1.0e-4
  r_av_mmHg_s_per_mL: 0.005
  l_av_mmHg_s2_per_mL: 1.0e-4
  p_pv_mmHg: 11.0                  # fit (PATIENT.md: 13)
  r_pv_mmHg_s_per_mL: 0.01         # fit (PATIENT.md: 0.05066), at its search bound
  r_c_mmHg_s_per_mL: 0.01          # fit (PATIENT.md: 0.03), at its search bound
  c_a_mL_per_mmHg: 1.57            # fit (PATIENT.md: 2.566)
  r_s_mmHg_s_per_mL: 0.848         # fit (PATIENT.md: 0.9652)
  p_ra_mmHg: 10.0                  # thesis 2.2.1
  initial_v_lv_mL: 300.0           # near the end-diastolic volume of the fitted steady state
  initial_v_la_mL: 70.0
  initial_p_a_mmHg: 80.0
