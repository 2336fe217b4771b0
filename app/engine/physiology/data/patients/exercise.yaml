# Condition 'exercise' of the library (issue 13 item 3). Moderate exercise of an LVAD patient: heart rate up, contractility up (sympathetic drive), systemic resistance down (muscle vasodilation), venous return up.
# Model: the Colacino-type patient of patient.py; every value not commented here is hf-partial's.
name: exercise
description: "Exercise on partial support: 120 bpm, higher contractility, lower systemic resistance"
default_pump_speed_rpm: 4450
default_heart_rate_bpm: 120
pump: true
sources:
  - "LVAD patients' exercise: CO rises by about 2-3 L/min, mostly through the native heart and HR (Jung MH, Gustafsson F, J Heart Lung Transplant 2015;34:1005) [from memory]"
  - "Parameters not named here: the thesis's heart-failure patient (hf-partial / hf-full, scripts/fit_patient.py)"
  - "Closed circulation: Ursino M, Am J Physiol 1998;275:H1733 (compliances), Guyton AC, Physiol Rev 1955;35:123 (right heart)"
  - "Simaan MA et al., IEEE TCST 2009;17:15, eq. 8: suction resistor"
targets:
  - {quantity: cardiac_output_L_min, low: 6.0, high: 9.0, source: "CO up by about 2 L/min (Jung 2015)"}
  - {quantity: mean_p_ao_mmHg, low: 70, high: 100, source: "MAP kept during exercise"}
  - {quantity: aortic_valve_open_beats, low: 10, high: 10, source: "the stronger heart ejects every beat"}
  - {quantity: suction_beats, low: 0, high: 0, source: "no suction"}
parameters:
  model: colacino2008
  p0_mmHg: 0.0                     # PATIENT.md §2
  edpvr_a_mmHg: 0.35               # PATIENT.md §2
  edpvr_k_per_mL: 0.012391         # fit
  v_d0_mL: 0.0                     # PATIENT.md §2
  p_peak_mmHg: 120                 # contractility +30 % over partial support
  v_s0_mL: 73.591                  # fit
  v_pk_mL: 308.33                  # fit
  t_max_ref_s: 0.15037             # fit
  relaxation_exponent: 8.4369      # fit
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
  r_c_mmHg_s_per_mL: 0.0079545     # fit
  c_a_mL_per_mmHg: 1.2485          # fit
  r_s_mmHg_s_per_mL: 0.55          # SVR -35 % (vasodilation)
  p_ra_mmHg: 10.0                  # thesis 2.2.1
  circulation: closed              # issue 13 item 2
  c_sv_mL_per_mmHg: 111.0          # Ursino 1998: splanchnic 61.11 + extrasplanchnic 50 mL/mmHg
  c_pv_mL_per_mmHg: 31.9           # Ursino 1998: pulmonary arteries 0.76 + peripheral 5.8 + veins 25.37 mL/mmHg
  rh_gain_mL_s_per_mmHg: 8.3517    # derived (scripts/fit_patient.py)
  rh_threshold_mmHg: 0.0           # Guyton 1955: right-heart output falls to zero near a right atrial pressure of 0
  suction_alpha_s_per_mL: 3.5      # Simaan 2009 eq. 8
  suction_threshold_mmHg: 1.0      # Simaan 2009 eq. 8
  initial_v_lv_mL: 290.38          # derived (scripts/fit_patient.py)
  initial_v_la_mL: 64.172          # derived (scripts/fit_patient.py)
  initial_p_a_mmHg: 70.773         # derived (scripts/fit_patient.py)
  initial_v_sv_mL: 1300            # venoconstriction mobilises stressed volume (+190 mL)
  initial_v_pv_mL: 363.17          # derived (scripts/fit_patient.py)
