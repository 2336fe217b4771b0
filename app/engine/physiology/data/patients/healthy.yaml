# Condition 'healthy' of the library (issue 13 item 3). A healthy left heart at rest (no pump): normal contractility, relaxation and volumes, normal right atrial pressure.
# Model: the Colacino-type patient of patient.py; every value not commented here is hf-partial's.
name: healthy
description: "Healthy adult at rest, no blood pump, 75 bpm"
default_pump_speed_rpm: 0
default_heart_rate_bpm: 75
pump: false
sources:
  - "Normal resting haemodynamics: MAP 70-105 mmHg, CO 4-8 L/min, PCWP 6-12 mmHg, RAP 2-6 mmHg (Guyton & Hall, Textbook of Medical Physiology, 13th ed., ch. 15-20) [from memory]"
  - "Stergiopulos N et al., Am J Physiol 1996;270:H2050: m2 = 21.9 in the normal heart; Suga H et al., Circ Res 1973;32:314: time to peak elastance about 0.3 s at 75 bpm [from memory]"
  - "Parameters not named here: the thesis's heart-failure patient (hf-partial / hf-full, scripts/fit_patient.py)"
  - "Closed circulation: Ursino M, Am J Physiol 1998;275:H1733 (compliances), Guyton AC, Physiol Rev 1955;35:123 (right heart)"
  - "Simaan MA et al., IEEE TCST 2009;17:15, eq. 8: suction resistor"
targets:
  - {quantity: mean_p_ao_mmHg, low: 85, high: 105, source: "normal MAP 70-105 mmHg"}
  - {quantity: p_ao_max_mmHg, low: 105, high: 140, source: "normal systolic 100-140 mmHg"}
  - {quantity: p_ao_min_mmHg, low: 60, high: 90, source: "normal diastolic 60-90 mmHg"}
  - {quantity: cardiac_output_L_min, low: 4.5, high: 7.0, source: "normal resting CO 4-8 L/min"}
  - {quantity: mean_p_la_mmHg, low: 4, high: 12, source: "normal PCWP 6-12 mmHg"}
  - {quantity: mean_p_ra_mmHg, low: 2, high: 7, source: "normal RAP 2-6 mmHg"}
  - {quantity: aortic_valve_open_beats, low: 10, high: 10, source: "ejects every beat"}
  - {quantity: dp_lv_max_mmHg_s, low: 1000, high: 2500, source: "normal +dP/dt 1200-2000 mmHg/s [from memory]"}
parameters:
  model: colacino2008
  p0_mmHg: 0.0                     # PATIENT.md §2
  edpvr_a_mmHg: 0.35               # PATIENT.md §2
  edpvr_k_per_mL: 0.02             # non-dilated LV: stiffer than the failing heart's fit
  v_d0_mL: 0.0                     # PATIENT.md §2
  p_peak_mmHg: 200                 # normal contractility: ESPVR peak chosen for 120/80 mmHg at 75 bpm
  v_s0_mL: 10                      # normal ESPVR dead volume (PATIENT.md §2: 20)
  v_pk_mL: 180                     # normal, non-dilated LV
  t_max_ref_s: 0.22                # Suga 1973: 0.24 s at 75 bpm after the sqrt timing rule
  relaxation_exponent: 21.9        # Stergiopulos 1996, normal heart
  hr_ref_bpm: 91.0                 # thesis heart rate
  timing_exponent: 0.5             # T_max, d_A ~ sqrt(t_c) (patient.py docstring)
  atrial_duration_ref_s: 0.16      # PATIENT.md §1
  e_a_min_mmHg_per_mL: 0.15        # PATIENT.md §2
  e_a_max_mmHg_per_mL: 0.30        # PATIENT.md §2
  v_a0_mL: 4.0                     # PATIENT.md §2
  r_mv_mmHg_s_per_mL: 0.005        # PATIENT.md §2
  l_mv_mmHg_s2_per_mL: 1.0e-4      # PATIENT.md §2
  r_av_mmHg_s_per_mL: 0.005        # PATIENT.md §2
  l_av_mmHg_s2_per_mL: 1.0e-4      # PATIENT.md §2
  p_pv_mmHg: 11.385                # fit
  r_pv_mmHg_s_per_mL: 0.0056       # Ursino 1998: pulmonary veins 0.0056 mmHg.s/mL
  r_c_mmHg_s_per_mL: 0.0398        # Simaan 2009 Table I
  c_a_mL_per_mmHg: 1.6             # normal total arterial compliance 1.5-2 mL/mmHg [from memory]
  r_s_mmHg_s_per_mL: 0.95          # normal SVR about 1000 dyn.s/cm5 (800-1200)
  p_ra_mmHg: 4                     # normal RAP 2-6 mmHg
  circulation: closed              # issue 13 item 2
  c_sv_mL_per_mmHg: 111.0          # Ursino 1998: splanchnic 61.11 + extrasplanchnic 50 mL/mmHg
  c_pv_mL_per_mmHg: 31.9           # Ursino 1998: pulmonary arteries 0.76 + peripheral 5.8 + veins 25.37 mL/mmHg
  rh_gain_mL_s_per_mmHg: 22        # normal heart: about 5.3 L/min at RAP 4 mmHg (Guyton 1955)
  rh_threshold_mmHg: 0.0           # Guyton 1955: right-heart output falls to zero near a right atrial pressure of 0
  suction_alpha_s_per_mL: 3.5      # Simaan 2009 eq. 8
  suction_threshold_mmHg: 1.0      # Simaan 2009 eq. 8
  initial_v_lv_mL: 130             # start
  initial_v_la_mL: 50              # start
  initial_p_a_mmHg: 90             # start
  initial_v_sv_mL: 444             # C_sv x 4 mmHg
  initial_v_pv_mL: 255             # C_pv x 8 mmHg
