# Fit result (written by scripts/fit_patient.py):
#   mean_p_ao_mmHg                          82.958  [81, 87]  ok
#   mean_p_la_mmHg                          11.108  [11, 15]  ok
#   cardiac_output_L_min                     5.185  [4.2, 5]  MISSED by 0.185 (non-binding)
#   mean_q_pump_L_min                        2.436  [1.95, 2.65]  ok (non-binding)
#   p_lv_max_mmHg                           91.996  [87.2, 95.2]  ok
#   p_lv_min_mmHg                            8.356  [4.5, 12.5]  ok
#   p_ao_max_mmHg                           91.168  [87.9, 95.9]  ok
#   p_ao_min_mmHg                           75.604  [67.5, 75.5]  MISSED by 0.104 (non-binding)
#   min_q_pump_L_min                         0.007  [-1, 0]  MISSED by 0.00708 (non-binding)
#   aortic_valve_open_beats                 10.000  [10, 10]  ok
#   dp_lv_min_mmHg_s                      -842.223  [-1200, -500]  ok
#   suction_beats                            0.000  [0, 0]  ok
#   mean_p_la_mmHg at 3000 rpm              11.994  [11.6, 40]  ok
#   mean_p_la_mmHg at 6000 rpm               7.817  [0, 11]  ok
#   lag_lv_rmse_mmHg                         3.185  [2.55, 3.2]  ok
#   lag_lv_max_mmHg                          7.090  [5.5, 8.5]  ok
#   lag_ao_rmse_mmHg                         0.604  [0.1, 0.68]  ok
#   lag_ao_max_mmHg                          2.026  [0.5, 3.2]  ok
# End of fit result.
# Heart failure with partial support (thesis section 2.2.1): Colacino-type left heart (thesis eq. 2.1,
# structure of /work/shared/spec/PATIENT.md §1, starting values PATIENT.md §2) in a closed circulation
# (patient.py docstring). Fields marked "fit" are written by scripts/fit_patient.py (at 91 bpm with the
# HeartMate 3 of Table 2.2 towards the targets below, pressures first; on the open circulation with the same
# steady state; no fitted value on a search bound; R_c comes out near 0, a two-element windkessel: the
# measured AO waveform is gentler, Table 3.4 AO e <= e*, than a characteristic resistance allows), shared
# with hf-full except the ESPVR peak pressure and the pump speed (thesis 2.2.1). The closed-circulation
# fields marked "derived" are set by the same script so that the closed loop has the fitted steady state.
# L_AV (aortic-valve inertance) is 11x PATIENT.md's 1e-4 mmHg.s2/mL and came from the fit of commit 041b78b;
# it is not a fitted field of scripts/fit_patient.py today. Re-fitted with PATIENT.md's 1e-4 (issue 13d) the
# binding targets miss (mean LAP 10.96, lag_ao_rmse 0.694, full-support AO max 82.3 mmHg), R_c sits on its
# bound and 11 validation cells fall outside instead of 7 (AO e max 5.3 mmHg against the thesis's 3.4), so
# the value stays. What it costs: the LV leads the aorta by up to 13 mmHg in early ejection, so on the
# atraumatic rig the pinch-valve line runs backwards (to -1.2 L/min, 11 % of the beat) where the thesis
# measured its flow all positive (section 3.2.2).
name: hf-partial
description: "Heart failure, partial support (thesis 2.2.1): ESPVR peak 92.5 mmHg, HeartMate 3 at 4450 rpm, aortic valve opens every beat"
default_pump_speed_rpm: 4450       # thesis 2.2.1
default_heart_rate_bpm: 91         # thesis 2.2.1 (Gupta et al.)
sources:
  - "Thesis section 2.2.1: HR 91 bpm, LAP 13, mean AoP 84, RAP 10 mmHg, CO 4.6 L/min, 4450 rpm -> 2.3 L/min, ESPVR peak 92.5 mmHg, aortic valve opens"
  - "Thesis section 3.2.2: measured p_LV 91.2/8.5, p_AO 91.9/71.5 mmHg, diastolic pump backflow to -0.3 L/min"
  - "PATIENT.md §1-§2 (Colacino et al., ASAIO J 2008, reconstruction) and notes/models.md §1.3"
  - "Stergiopulos N, Meister JJ, Westerhof N, Am J Physiol 1996;270:H2050: double-Hill activation (m2 = 21.9 normal heart)"
  - "Weiss JL et al., J Clin Invest 1976;58:751 and Zile MR et al., N Engl J Med 2004;350:1953: slowed relaxation in heart failure, peak -dP/dt well below the normal -1500 to -2000 mmHg/s [from memory]"
  - "Ursino M, Am J Physiol 1998;275:H1733 (parameters as in github matthiaszeller/VAD-0D-DNN ModelParametersNH): systemic veins 61.11 + 50 mL/mmHg, pulmonary 0.76 + 5.8 + 25.37 mL/mmHg"
  - "Guyton AC, Physiol Rev 1955;35:123: right-heart output rising linearly with right atrial pressure (Starling)"
  - "Simaan MA et al., IEEE TCST 2009;17:15, eq. 8: suction resistor alpha = 3.5 mmHg.s/mL per mmHg below x1bar = 1 mmHg"
targets:
  - {quantity: mean_p_ao_mmHg, low: 81, high: 87, source: "thesis 2.2.1 (84 mmHg), issue 13 band ±3"}
  - {quantity: mean_p_la_mmHg, low: 11, high: 15, source: "thesis 2.2.1 (13 mmHg), issue 13 band ±2"}
  - {quantity: cardiac_output_L_min, low: 4.2, high: 5.0, binding: false, source: "thesis 2.2.1 (4.6 L/min), issue 13 band ±0.4; non-binding: at the thesis pressures the Boës HeartMate 3 fit (Table 2.2) delivers more flow than the thesis's pump did (notes/models.md §3.5: about +0.8 L/min at the measured head), the pressures come first (issue 13 item 1); the fit result above says by how much"}
  - {quantity: mean_q_pump_L_min, low: 1.95, high: 2.65, binding: false, source: "thesis 2.2.1 (2.3 L/min at 4450 rpm), issue 13 band ±0.35; non-binding: at the thesis pressures the Boës HeartMate 3 fit (Table 2.2) delivers more flow than the thesis's pump did (notes/models.md §3.5: about +0.8 L/min at the measured head), the pressures come first (issue 13 item 1); the fit result above says by how much"}
  - {quantity: p_lv_max_mmHg, low: 87.2, high: 95.2, source: "thesis 3.2.2 measured 91.2 mmHg, ±4"}
  - {quantity: p_lv_min_mmHg, low: 4.5, high: 12.5, source: "thesis 3.2.2 measured 8.5 mmHg, ±4"}
  - {quantity: p_ao_max_mmHg, low: 87.9, high: 95.9, source: "thesis 3.2.2 measured 91.9 mmHg, ±4"}
  - {quantity: p_ao_min_mmHg, low: 67.5, high: 75.5, binding: false, source: "thesis 3.2.2 measured 71.5 mmHg, ±4; non-binding: with the mean AoP of 84 ± 3 (>= 81) and the measured maximum 91.9 a minimum below 75.5 needs a steeper pulse than the measured LV waveform gives; the fit meets the mean first (fit result above)"}
  - {quantity: min_q_pump_L_min, low: -1.0, high: 0.0, binding: false, source: "thesis 3.2.2: diastolic backflow to -0.3 L/min; non-binding: the Boës HeartMate 3 fit reaches zero diastolic flow at these pressures but no backflow (its shut-off head at 4450 rpm is 73 mmHg, the diastolic head about 67-70 mmHg); the thesis's pump, delivering less flow (notes/models.md §3.5), ran backwards"}
  - {quantity: aortic_valve_open_beats, low: 10, high: 10, source: "thesis 2.2.1: the aortic valve opens every beat"}
  - {quantity: dp_lv_min_mmHg_s, low: -1200, high: -500, source: "failing-heart relaxation (Zile 2004), issue 13: not steeper than about 1.7x the +dP/dt"}
  - {quantity: suction_beats, low: 0, high: 0, source: "no suction at the thesis's operating point"}
  - {quantity: mean_p_la_mmHg, low: 11.6, high: 40, speed_rpm: 3000, source: "closed circulation: a slower pump congests the lungs (issue 13 item 2): above the 11.1 mmHg of 4450 rpm; in partial support the native heart takes over most of the flow, so the rise is small (full support: +9 mmHg)"}
  - {quantity: mean_p_la_mmHg, low: 0, high: 11, speed_rpm: 6000, source: "closed circulation: a faster pump unloads the LA (issue 13 item 2)"}
  - {quantity: lag_lv_rmse_mmHg, low: 2.55, high: 3.2, source: "Table 3.4 MIMO e LV RMSE 3.02 less its e* 0.89 in quadrature: 2.89 (a perfect controller of G_c1 leaves this lag)"}
  - {quantity: lag_lv_max_mmHg, low: 5.5, high: 8.5, source: "Table 3.4 MIMO e LV max 7.92"}
  - {quantity: lag_ao_rmse_mmHg, low: 0.1, high: 0.68, source: "Table 3.4 MIMO e AO RMSE 0.68, no larger than its e* 0.69: the AO waveform is gentle, its lag at most the measured e"}
  - {quantity: lag_ao_max_mmHg, low: 0.5, high: 3.2, source: "Table 3.4 MIMO e AO max 3.41"}
parameters:
  model: colacino2008
  p0_mmHg: 0.0                     # PATIENT.md §2
  edpvr_a_mmHg: 0.81125            # fit
  edpvr_k_per_mL: 0.014786         # fit
  v_d0_mL: 0.0                     # PATIENT.md §2
  p_peak_mmHg: 92.5                # thesis 2.2.1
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
  rh_gain_mL_s_per_mmHg: 8.636     # derived (scripts/fit_patient.py)
  rh_threshold_mmHg: 0.0           # Guyton 1955: right-heart output falls to zero near a right atrial pressure of 0
  suction_alpha_s_per_mL: 3.5      # Simaan 2009 eq. 8
  suction_threshold_mmHg: 1.0      # Simaan 2009 eq. 8
  initial_v_lv_mL: 191.12          # derived (scripts/fit_patient.py)
  initial_v_la_mL: 64.989          # derived (scripts/fit_patient.py)
  initial_p_a_mmHg: 77.45          # derived (scripts/fit_patient.py)
  initial_v_sv_mL: 1110            # derived (scripts/fit_patient.py)
  initial_v_pv_mL: 368.1           # derived (scripts/fit_patient.py)
