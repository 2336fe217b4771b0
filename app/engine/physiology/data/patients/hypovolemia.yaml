# Condition 'hypovolemia' of the library (issue 13 item 3). Hypovolemia (bleeding, dehydration): 500 mL less stressed volume. At 5450 rpm the LV still fills; raising the speed sucks it empty (suction, Simaan 2009).
# Model: the Colacino-type patient of patient.py; every parameter not listed here is hf-full's (base).
name: hypovolemia
base: hf-full
description: "Hypovolemia (stressed volume -500 mL) on full support: suction within the HeartMate 3's speeds"
default_pump_speed_rpm: 5450
default_heart_rate_bpm: 91
pump: true
sources:
  - "Suction as the LV empties at high speed: Simaan 2009 section V (onset near 15 500 rpm in their pump); HeartMate 3 speed range 3000-9000 rpm (Abbott IFU) [from memory]"
  - "Parameters not named here: the thesis's heart-failure patient (hf-partial / hf-full, scripts/fit_patient.py)"
  - "Closed circulation: Ursino M, Am J Physiol 1998;275:H1733 (compliances), Guyton AC, Physiol Rev 1955;35:123 (right heart)"
  - "Simaan MA et al., IEEE TCST 2009;17:15, eq. 8: suction resistor"
targets:
  - {quantity: suction_beats, low: 0, high: 0, speed_rpm: 4450, source: "no suction at 4450 rpm"}
  - {quantity: suction_beats, low: 5, high: 10, speed_rpm: 7000, source: "suction at 7000 rpm, within the HeartMate 3's range"}
  - {quantity: mean_p_la_mmHg, low: 0, high: 10, source: "low filling pressure"}
  - {quantity: suction_beats, low: 0, high: 0, source: "no suction yet at the full-support speed"}
parameters:
  initial_v_sv_mL: 610             # 1110 - 500 mL: hypovolemia
