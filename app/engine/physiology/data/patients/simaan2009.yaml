# Simaan MA, Ferreira A, Chen S, Antaki JF, Galati DG, "A Dynamical State Space Representation and
# Performance Analysis of a Feedback-Controlled Rotary Left Ventricular Assist Device",
# IEEE Trans. Control Syst. Technol. 17(1):15-28, 2009: Table I and the initial state of its
# 75 bpm simulation (values as restated in /work/shared/spec/PATIENT.md §3 and notes/models.md §2.3).
# Published result without a pump at 75 bpm: aortic pressure 117/77 mmHg, mean 99 mmHg, CO 5.21 L/min.
name: simaan2009
description: Simaan et al. 2009 closed-loop left heart (PATIENT.md §3), the integrator cross-check
# Speed used when a pump is run with this heart: the full-support speed of the thesis (no published value
# for the HeartMate 3 with this heart; Simaan's own pump is an axial pump at 12000-18000 rpm).
default_pump_speed_rpm: 5450
parameters:
  model: simaan2009
  r_s_mmHg_s_per_mL: 1.0
  r_m_mmHg_s_per_mL: 0.005
  r_a_mmHg_s_per_mL: 0.001
  r_c_mmHg_s_per_mL: 0.0398
  c_r_mL_per_mmHg: 4.4
  c_s_mL_per_mmHg: 1.33
  c_a_mL_per_mmHg: 0.08
  l_s_mmHg_s2_per_mL: 0.0005
  v0_mL: 10.0
  e_max_mmHg_per_mL: 2.0
  e_min_mmHg_per_mL: 0.06
  t_max_offset_s: 0.2     # T_max = 0.2 + 0.15 t_c (Simaan 2009 eq. 3)
  t_max_slope: 0.15
  initial_v_lv_mL: 140.0
  initial_p_la_mmHg: 8.0
  initial_p_s_mmHg: 80.0
  initial_p_ao_mmHg: 80.0
  initial_q_t_mL_s: 0.0
