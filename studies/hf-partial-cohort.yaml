name: hf-partial-cohort
description: >
  A virtual cohort of 1000 patients around hf-partial (thesis partial support, 91 bpm, HeartMate 3 at 4450 rpm):
  contractility, systemic resistance and blood volume drawn uniformly; how pump flow, pressures, valve opening and
  suction spread across patients.
kind: patient
condition: hf-partial
duration_s: 15
design: {kind: random, members: 1000, seed: 1}
parameters:
  contractility: {low: 0.7, high: 1.3}
  systemic_resistance: {low: 0.7, high: 1.4}
  blood_volume_change_mL: {low: -400, high: 400}
