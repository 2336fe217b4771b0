# Step from partial to full support at t = 5 s, shown over 15 s (thesis section 2.4.2, Fig. 3.8-3.9;
# MODEL.md §10 item 3): pump 4450 -> 5450 rpm and ESPVR peak 92.5 -> 40 mmHg at once, 91 bpm.
# The pump speed and the ESPVR peak come from the two conditions' patient sets.
name: partial-to-full-step
description: Partial to full support at t = 5 s (speed and ESPVR peak at once), 91 bpm, 15 s
rig: atraumatic
controller:
  kind: mimo
segments:
  - name: partial
    duration_s: 5
    condition: partial
    hr_bpm: 91
    analysis: {start_s: 0, end_s: 5}
  - name: full
    duration_s: 10
    condition: full
    hr_bpm: 91
    transition: step
    analysis: {start_s: 0, end_s: 10}
