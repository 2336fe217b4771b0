name: speed-window
description: >
  HeartMate 3 speed ramp, 3000-7000 rpm, across the condition library: for each condition the window of speeds
  where the aortic valve still opens and the LV does not suck (aortic_valve_open_beats > 0, suction_beats = 0).
kind: patient
condition: hf-partial
duration_s: 15
design: {kind: grid}
parameters:
  condition: {values: [hf-partial, hf-full, severe-hf, exercise, hypovolemia, hypertension, recovery]}
  pump_speed_rpm: {low: 3000, high: 7000, steps: 17}
