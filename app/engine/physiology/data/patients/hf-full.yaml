# Fit result (written by scripts/fit_patient.py):
#   mean_p_ao_mmHg                          81.014  [81, 87]  ok
#   mean_p_la_mmHg                          11.118  [11, 15]  ok
#   cardiac_output_L_min                     5.046  [4.2, 5]  MISSED by 0.0462 (non-binding)
#   mean_q_pump_L_min                        5.046  [4.25, 4.95]  MISSED by 0.0962 (non-binding)
#   p_lv_max_mmHg                           44.515  [44.3, 52.3]  ok
#   p_lv_min_mmHg                            9.140  [6.7, 14.7]  ok
#   p_ao_max_mmHg                           81.689  [74.2, 82.2]  ok
#   p_ao_min_mmHg                           80.432  [72.3, 80.3]  MISSED by 0.132 (non-binding)
#   aortic_valve_open_beats                  0.000  [0, 0]  ok
#   suction_beats                            0.000  [0, 0]  ok
#   mean_p_la_mmHg at 3000 rpm              20.587  [15, 40]  ok
#   lag_lv_rmse_mmHg                         1.369  [1.1, 1.45]  ok
#   lag_lv_max_mmHg                          3.352  [3, 4.6]  ok
#   lag_ao_rmse_mmHg                         0.037  [0, 0.3]  ok
# End of fit result.
# Heart failure with full support (thesis section 2.2.1): Colacino-type left heart (thesis eq. 2.1,
# structure of /work/shared/spec/PATIENT.md §1, starting values PATIENT.md §2) in a closed circulation
# (patient.py docstring). Fields marked "fit" are written by scripts/fit_patient.py (at 91 bpm with the
# HeartMate 3 of Table 2.2 towards the targets below, pressures first; on the open circulation with the same
# steady state; no fitted value on a search bound; R_c comes out near 0, a two-element windkessel: the
# measured AO waveform is gentler, Table 3.4 AO e <= e*, than a characteristic resistance allows), shared
# with hf-partial except the ESPVR peak pressure and the pump speed (thesis 2.2.1). The closed-circulation
# fields marked "derived" are set by the same script so that the closed loop has the fitted steady state.
# L_AV: see hf-partial.yaml (the fit of commit 041b78b; PATIENT.md's 1e-4 misses the targets on a re-fit).
name: hf-full
description: "Heart failure, full support (thesis 2.2.1): ESPVR peak 40 mmHg, HeartMate 3 at 5450 rpm, aortic valve stays closed"
default_pump_speed_rpm: 5450       # thesis 2.2.1
default_heart_rate_bpm: 91         # thesis 2.2.1 (Gupta et al.)
sources:
  - "Thesis section 2.2.1: HR 91 bpm, LAP 13, mean AoP 84, RAP 10 mmHg, CO 4.6 L/min, 5450 rpm -> 4.6 L/min, ESPVR peak 40 mmHg, aortic valve stays closed"
  - "Thesis section 3.2.2: measured p_LV 48.3/10.7, p_AO 78.2/76.3 mmHg, pump flow 4.5 ± 0.6 L/min"
  - "PATIENT.md §1-§2 (Colacino et al., ASAIO J 2008, reconstruction) and notes/models.md §1.3, §3.5 (the Boës HeartMate 3 fit delivers more flow than the thesis's pump)"
  - "Stergiopulos N, Meister JJ, Westerhof N, Am J Physiol 1996;270:H2050: double-Hill activation"
  - "Ursino M, Am J Physiol 1998;275:H1733 (parameters as in github matthiaszeller/VAD-0D-DNN ModelParametersNH): venous and pulmonary compliances"
  - "Guyton AC, Physiol Rev 1955;35:123: right-heart output rising linearly with right atrial pressure (Starling)"
  - "Simaan MA et al., IEEE TCST 2009;17:15, eq. 8: suction resistor"
targets:
  - {quantity: mean_p_ao_mmHg, low: 81, high: 87, source: "thesis 2.2.1 (84 mmHg), issue 13 band ±3"}
  - {quantity: mean_p_la_mmHg, low: 11, high: 15, source: "thesis 2.2.1 (13 mmHg), issue 13 band ±2"}
  - {quantity: cardiac_output_L_min, low: 4.2, high: 5.0, binding: false, source: "thesis 2.2.1 (4.6 L/min), issue 13 band ±0.4; non-binding: at the thesis pressures the Boës HeartMate 3 fit (Table 2.2) delivers more flow than the thesis's pump did (notes/models.md §3.5: about +0.8 L/min at the measured head), the pressures come first (issue 13 item 1); the fit result above says by how much"}
  - {quantity: mean_q_pump_L_min, low: 4.25, high: 4.95, binding: false, source: "thesis 2.2.1 (4.6 L/min at 5450 rpm), issue 13 band ±0.35; non-binding: at the thesis pressures the Boës HeartMate 3 fit (Table 2.2) delivers more flow than the thesis's pump did (notes/models.md §3.5: about +0.8 L/min at the measured head), the pressures come first (issue 13 item 1); the fit result above says by how much"}
  - {quantity: p_lv_max_mmHg, low: 44.3, high: 52.3, source: "thesis 3.2.2 measured 48.3 mmHg, ±4"}
  - {quantity: p_lv_min_mmHg, low: 6.7, high: 14.7, source: "thesis 3.2.2 measured 10.7 mmHg, ±4"}
  - {quantity: p_ao_max_mmHg, low: 74.2, high: 82.2, source: "thesis 3.2.2 measured 78.2 mmHg, ±4"}
  - {quantity: p_ao_min_mmHg, low: 72.3, high: 80.3, binding: false, source: "thesis 3.2.2 measured 76.3 mmHg, ±4; non-binding: the measured AO in full support (76.3-78.2, mean about 77) lies below the target mean 84 ± 3; the fit meets the mean (>= 81) with a pulse of about 1.3 mmHg, so the minimum sits just above 80.3 (fit result above)"}
  - {quantity: aortic_valve_open_beats, low: 0, high: 0, source: "thesis 2.2.1: the aortic valve stays closed"}
  - {quantity: suction_beats, low: 0, high: 0, source: "no suction at the thesis's operating point"}
  - {quantity: mean_p_la_mmHg, low: 15, high: 40, speed_rpm: 3000, source: "closed circulation: a slower pump congests the lungs (issue 13 item 2)"}
  - {quantity: lag_lv_rmse_mmHg, low: 1.1, high: 1.45, source: "Table 3.4 MIMO e LV RMSE 1.38 less its e* 0.41 in quadrature: 1.32"}
  - {quantity: lag_lv_max_mmHg, low: 3.0, high: 4.6, source: "Table 3.4 MIMO e LV max 4.34"}
  - {quantity: lag_ao_rmse_mmHg, low: 0.0, high: 0.3, source: "Table 3.4 MIMO e AO RMSE 0.29"}
parameters:
  model: colacino2008
  p0_mmHg: 0.0                     # PATIENT.md §2
  edpvr_a_mmHg: 0.81125            # fit
  edpvr_k_per_mL: 0.014786         # fit
  v_d0_mL: 0.0                     # PATIENT.md §2
  p_peak_mmHg: 40.0                # thesis 2.2.1
  v_s0_mL: 20                      # PATIENT.md §2
  v_pk_mL: 238.6                   # fit
  t_max_ref_s: 0.21249             # fit
  relaxation_exponent: 9.5452      # fit
  hr_ref_bpm: 91.0                 # thesis heart rate
  timing_exponent: 0.33333         # Fridericia 1920: systole ~ cube root of t_c (patient.py docstring)
  atrial_duration_ref_s: 0.16      # PATIENT.md §1
  e_a_min_mmHg_per_mL: 0.15        # PATIENT.md §2
  e_a_max_mmHg_per_mL: 0.30        # PATIENT.md §2
  v_a0_mL: 4.0                     # PATIENT.md §2
  r_mv_mmHg_s_per_mL: 0.005        # PATIENT.md §2
  l_mv_mmHg_s2_per_mL: 1.0e-4      # PATIENT.md §2
  r_av_mmHg_s_per_mL: 0.005        # PATIENT.md §2
  l_av_mmHg_s2_per_mL: 0.0011416   # fit of commit 041b78b, not re-fitted (header)
  p_pv_mmHg: 11.539                # fit
  r_pv_mmHg_s_per_mL: 0.0056       # Ursino 1998: pulmonary veins 0.0056 mmHg.s/mL
  r_c_mmHg_s_per_mL: 0.00055584    # fit
  c_a_mL_per_mmHg: 2.0706          # fit
  r_s_mmHg_s_per_mL: 0.84374       # fit
  p_ra_mmHg: 10.0                  # thesis 2.2.1
  circulation: closed              # issue 13 item 2
  c_sv_mL_per_mmHg: 111.0          # Ursino 1998: splanchnic 61.11 + extrasplanchnic 50 mL/mmHg
  c_pv_mL_per_mmHg: 31.9           # Ursino 1998: pulmonary arteries 0.76 + peripheral 5.8 + veins 25.37 mL/mmHg
  rh_gain_mL_s_per_mmHg: 8.405     # derived (scripts/fit_patient.py)
  rh_threshold_mmHg: 0.0           # Guyton 1955: right-heart output falls to zero near a right atrial pressure of 0
  suction_alpha_s_per_mL: 3.5      # Simaan 2009 eq. 8
  suction_threshold_mmHg: 1.0      # Simaan 2009 eq. 8
  initial_v_lv_mL: 183.42          # derived (scripts/fit_patient.py)
  initial_v_la_mL: 64.937          # derived (scripts/fit_patient.py)
  initial_p_a_mmHg: 80.495         # derived (scripts/fit_patient.py)
  initial_v_sv_mL: 1110            # derived (scripts/fit_patient.py)
  initial_v_pv_mL: 368.1           # derived (scripts/fit_patient.py)
