# Condition 'exercise' of the library (issue 13 item 3). Moderate exercise of an LVAD patient: heart rate up, contractility up (sympathetic drive), systemic resistance down (muscle vasodilation), venous return up.
# Model: the Colacino-type patient of patient.py; every parameter not listed here is hf-partial's (base).
name: exercise
base: hf-partial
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
  p_peak_mmHg: 120                 # contractility +30 % over partial support
  r_s_mmHg_s_per_mL: 0.55          # SVR -35 % (vasodilation)
  initial_v_sv_mL: 1300            # venoconstriction mobilises stressed volume (+190 mL)
