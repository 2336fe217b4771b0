name: hf-partial-sensitivity
description: >
  Which patient input moves the hemodynamics of partial support most? A Sobol design (SALib, Saltelli's sample,
  64 x (4 + 2) = 384 members) over HeartMate 3 speed, contractility, systemic resistance and blood volume around
  hf-partial; first-order and total indices of every output in indices.json.
kind: patient
condition: hf-partial
duration_s: 15
design: {kind: sobol, n: 64, seed: 1}
parameters:
  pump_speed_rpm: {low: 4000, high: 5500}
  contractility: {low: 0.7, high: 1.3}
  systemic_resistance: {low: 0.7, high: 1.4}
  blood_volume_change_mL: {low: -400, high: 400}
