# Condition 'healthy' of the library (issue 13 item 3). A healthy left heart at rest (no pump): normal contractility, relaxation and volumes, normal right atrial pressure.
# Model: the Colacino-type patient of patient.py; every parameter not listed here is hf-partial's (base).
name: healthy
base: hf-partial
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
  p_peak_mmHg: 200                 # normal contractility: ESPVR peak chosen for 120/80 mmHg at 75 bpm
  v_s0_mL: 10                      # normal ESPVR dead volume (PATIENT.md §2: 20)
  v_pk_mL: 180                     # normal, non-dilated LV
  edpvr_k_per_mL: 0.02             # non-dilated LV: stiffer than the failing heart's fit
  t_max_ref_s: 0.22                # Suga 1973: 0.24 s at 75 bpm after the sqrt timing rule
  relaxation_exponent: 21.9        # Stergiopulos 1996, normal heart
  r_s_mmHg_s_per_mL: 0.95          # normal SVR about 1000 dyn.s/cm5 (800-1200)
  c_a_mL_per_mmHg: 1.6             # normal total arterial compliance 1.5-2 mL/mmHg [from memory]
  r_c_mmHg_s_per_mL: 0.0398        # Simaan 2009 Table I
  p_ra_mmHg: 4                     # normal RAP 2-6 mmHg
  rh_gain_mL_s_per_mmHg: 22        # normal heart: about 5.3 L/min at RAP 4 mmHg (Guyton 1955)
  initial_v_lv_mL: 130             # start
  initial_v_la_mL: 50              # start
  initial_p_a_mmHg: 90             # start
  initial_v_sv_mL: 444             # C_sv x 4 mmHg
  initial_v_pv_mL: 255             # C_pv x 8 mmHg
