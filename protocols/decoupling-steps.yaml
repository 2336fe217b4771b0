# Decoupling check (thesis section 3.1.1, Fig. 3.1; MODEL.md §10 item 1): no patient, consecutive
# reference steps on each output at 2.5 s, 5 s and 7.5 s with different amplitudes, state-of-the-art
# design under the decoupling control law (2.52). A decoupled loop moves only the stepped output.
# The thesis does not print its amplitudes; these stay inside the operating ranges of limits.py.
name: decoupling-steps
description: Reference steps on p_LV (2.5 s), p_AO (5 s) and h_AO (7.5 s), state-of-the-art design
rig: sota
controller:
  kind: mimo
segments:
  - name: steps
    duration_s: 10
    pump_speed_rpm: 4450
    references:
      initial: {p_lv_mmHg: 20, p_ao_mmHg: 80, h_ao_mm: 35}
      steps:
        - {t_s: 2.5, p_lv_mmHg: 60}
        - {t_s: 5.0, p_ao_mmHg: 100}
        - {t_s: 7.5, h_ao_mm: 40}
    analysis: {start_s: 0, end_s: 10}
