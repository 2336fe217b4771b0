# Full support (aortic valve stays closed, ESPVR peak 40 mmHg, 5450 rpm) at 60 bpm, steady state (thesis section 3.2.2, Table 3.5; MODEL.md §4, §10 item 2).
# The first 10 s let the patient, the levels and the level law settle; metrics over the last 10 s.
name: full-60
description: Full support (aortic valve stays closed, ESPVR peak 40 mmHg, 5450 rpm) at 60 bpm, metrics over the last 10 s
rig: atraumatic
controller:
  kind: mimo
realism:
  profile: default
  seed: 0
segments:
  - name: full-60
    duration_s: 20
    condition: full
    hr_bpm: 60
    analysis: {start_s: 10, end_s: 20}
