# Heart-rate steps 60 -> 91 -> 120 bpm in partial support (thesis section 3.2.2, Table 3.5: the error
# grows by about 0.01 mmHg/bpm). Each rate runs 20 s; metrics over the last 10 s of each.
name: hr-steps
description: Partial support, heart rate stepped 60 -> 91 -> 120 bpm, 20 s each
rig: atraumatic
controller:
  kind: mimo
segments:
  - name: hr-60
    duration_s: 20
    condition: partial
    hr_bpm: 60
    analysis: {start_s: 10, end_s: 20}
  - name: hr-91
    duration_s: 20
    condition: partial
    hr_bpm: 91
    analysis: {start_s: 10, end_s: 20}
  - name: hr-120
    duration_s: 20
    condition: partial
    hr_bpm: 120
    analysis: {start_s: 10, end_s: 20}
