# Condition 'hypertension' of the library (issue 13 item 3). Hypertension: higher systemic resistance and lower arterial compliance; the HeartMate 3's flow falls with the higher afterload.
# Model: the Colacino-type patient of patient.py; every parameter not listed here is hf-partial's (base).
name: hypertension
base: hf-partial
description: "Hypertension on partial support: systemic resistance +80 %, stiffer arteries"
default_pump_speed_rpm: 4450
default_heart_rate_bpm: 91
pump: true
sources:
  - "Hypertension in LVAD patients (MAP > 90 mmHg) lowers pump flow and raises stroke risk (Saeed O et al., Circ Heart Fail 2015) [from memory]"
  - "Parameters not named here: the thesis's heart-failure patient (hf-partial / hf-full, scripts/fit_patient.py)"
  - "Closed circulation: Ursino M, Am J Physiol 1998;275:H1733 (compliances), Guyton AC, Physiol Rev 1955;35:123 (right heart)"
  - "Simaan MA et al., IEEE TCST 2009;17:15, eq. 8: suction resistor"
targets:
  - {quantity: mean_p_ao_mmHg, low: 95, high: 130, source: "hypertensive MAP > 90 mmHg"}
  - {quantity: mean_q_pump_L_min, low: 0.0, high: 2.0, source: "pump flow falls below partial support's 2.3 L/min"}
  - {quantity: aortic_valve_open_beats, low: 10, high: 10, source: "the aortic valve still opens"}
parameters:
  r_s_mmHg_s_per_mL: 1.55          # SVR +80 %
  c_a_mL_per_mmHg: 0.9             # stiffer arteries -30 %
