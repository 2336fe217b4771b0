# Condition 'recovery' of the library (issue 13 item 3). Myocardial recovery under support: the ESPVR peak rises back above partial support's; at the full-support speed the LV again opens the aortic valve.
# Model: the Colacino-type patient of patient.py; every parameter not listed here is hf-full's (base).
name: recovery
base: hf-full
description: "Myocardial recovery at full-support speed: contractility regained, the aortic valve opens again"
default_pump_speed_rpm: 5450
default_heart_rate_bpm: 91
pump: true
sources:
  - "Recovery on LVAD support, aortic valve opening as its sign (Birks EJ et al., N Engl J Med 2006;355:1873) [from memory]"
  - "Parameters not named here: the thesis's heart-failure patient (hf-partial / hf-full, scripts/fit_patient.py)"
  - "Closed circulation: Ursino M, Am J Physiol 1998;275:H1733 (compliances), Guyton AC, Physiol Rev 1955;35:123 (right heart)"
  - "Simaan MA et al., IEEE TCST 2009;17:15, eq. 8: suction resistor"
targets:
  - {quantity: aortic_valve_open_beats, low: 5, high: 10, source: "the aortic valve opens again at 5450 rpm"}
  - {quantity: mean_q_aortic_valve_L_min, low: 0.2, high: 4.0, source: "native ejection"}
  - {quantity: suction_beats, low: 0, high: 0, source: "no suction"}
parameters:
  p_peak_mmHg: 130                 # contractility regained
