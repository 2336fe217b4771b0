# Condition 'severe-hf' of the library (issue 13 item 3). Severe heart failure: contractility below the thesis's full-support patient, vasoconstriction; the pump carries the whole output.
# Model: the Colacino-type patient of patient.py; every parameter not listed here is hf-full's (base).
name: severe-hf
base: hf-full
description: "Severe heart failure (ESPVR peak 30 mmHg, higher SVR) on full support at 5450 rpm"
default_pump_speed_rpm: 5450
default_heart_rate_bpm: 91
pump: true
sources:
  - "Thesis 2.2.1: contractility is set by the ESPVR peak (40 mmHg full support); severe HF here 30 mmHg"
  - "INTERMACS 1-2 haemodynamics: CI < 2.2 L/min/m2, PCWP > 18 mmHg without support [from memory]"
  - "Parameters not named here: the thesis's heart-failure patient (hf-partial / hf-full, scripts/fit_patient.py)"
  - "Closed circulation: Ursino M, Am J Physiol 1998;275:H1733 (compliances), Guyton AC, Physiol Rev 1955;35:123 (right heart)"
  - "Simaan MA et al., IEEE TCST 2009;17:15, eq. 8: suction resistor"
targets:
  - {quantity: aortic_valve_open_beats, low: 0, high: 0, source: "the aortic valve stays closed"}
  - {quantity: cardiac_output_L_min, low: 3.8, high: 5.5, source: "full support keeps the output"}
  - {quantity: mean_p_ao_mmHg, low: 75, high: 100, source: "perfusion pressure with support"}
  - {quantity: mean_p_la_mmHg, low: 5, high: 18, source: "decongested on support"}
  - {quantity: mean_p_la_mmHg, low: 18, high: 45, speed_rpm: 3000, source: "congested when the pump slows to 3000 rpm"}
  - {quantity: suction_beats, low: 0, high: 0, source: "no suction at 5450 rpm"}
parameters:
  p_peak_mmHg: 30                  # lower than the thesis's full support (40)
  r_s_mmHg_s_per_mL: 1             # vasoconstricted: +17 % over the fit
