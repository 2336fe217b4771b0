"""The thesis's measured error tables (section 3.2, Tables 3.3-3.5), cell by cell, mmHg.

Transcribed from /work/shared/notes/validation-targets.md (checked against the thesis text). Keys:
(design, condition) with design 'sota' (MCL, gear pump) or 'atraumatic' (A-MCL, pinch valve) and
condition 'partial' / 'full'; values per signal 'p_lv' / 'p_ao' with the keys of the run metrics
(e_rmse_mmHg, e_max_mmHg, e_star_rmse_mmHg, e_star_max_mmHg). Used by scripts/validate.py and its tests.
"""

TABLE_3_3_SISO_91 = {
    ("sota", "partial"): {"p_lv": {"e_rmse_mmHg": 3.7955, "e_max_mmHg": 15.9433},
                          "p_ao": {"e_rmse_mmHg": 2.1550, "e_max_mmHg": 5.9737}},
    ("sota", "full"): {"p_lv": {"e_rmse_mmHg": 2.8061, "e_max_mmHg": 10.4007},
                       "p_ao": {"e_rmse_mmHg": 1.0173, "e_max_mmHg": 2.6196}},
    ("atraumatic", "partial"): {"p_lv": {"e_rmse_mmHg": 4.1462, "e_max_mmHg": 15.0668},
                                "p_ao": {"e_rmse_mmHg": 2.8537, "e_max_mmHg": 9.6307}},
    ("atraumatic", "full"): {"p_lv": {"e_rmse_mmHg": 2.3005, "e_max_mmHg": 10.6074},
                             "p_ao": {"e_rmse_mmHg": 2.0674, "e_max_mmHg": 6.7906}},
}
"""Table 3.3: SISO PI control at 91 bpm, absolute error e."""


def _cells(lv, ao):
    keys = ("e_rmse_mmHg", "e_max_mmHg", "e_star_rmse_mmHg", "e_star_max_mmHg")
    return {"p_lv": dict(zip(keys, lv)), "p_ao": dict(zip(keys, ao))}


TABLE_3_4_MIMO_91 = {
    ("sota", "partial"): _cells((3.0234, 7.9162, 0.8916, 3.8984), (0.6792, 3.4142, 0.6894, 3.0276)),
    ("sota", "full"): _cells((1.3767, 4.3398, 0.4088, 2.4360), (0.2873, 1.0724, 0.2918, 1.1151)),
    ("atraumatic", "partial"): _cells((2.9575, 8.3104, 0.8378, 4.3240), (0.5633, 1.4237, 0.6307, 1.5027)),
    ("atraumatic", "full"): _cells((1.3559, 4.0895, 0.3706, 2.3505), (0.2322, 0.8523, 0.2579, 0.9148)),
}
"""Table 3.4: decoupling MIMO control at 91 bpm, e and e*."""

TABLE_3_5_MIMO_60_120 = {
    60: {("sota", "partial"): _cells((2.2261, 7.7320, 0.7130, 3.3898), (0.5744, 2.5953, 0.4999, 2.2194)),
         ("sota", "full"): _cells((1.0936, 4.3511, 0.3114, 2.2773), (0.2469, 0.9997, 0.2527, 1.0723)),
         ("atraumatic", "partial"): _cells((2.2228, 6.8182, 0.6063, 2.7200), (0.5288, 1.7084, 0.6194, 1.6976)),
         ("atraumatic", "full"): _cells((0.9696, 3.4411, 0.2370, 1.1421), (0.2498, 0.8060, 0.2711, 0.8909))},
    120: {("sota", "partial"): _cells((3.6601, 9.1234, 1.1035, 4.5555), (0.7453, 3.2823, 0.8122, 2.8337)),
          ("sota", "full"): _cells((1.6763, 5.2969, 0.4823, 3.1301), (0.2749, 1.2682, 0.2792, 1.3159)),
          ("atraumatic", "partial"): _cells((3.4220, 9.2322, 1.2285, 5.6427), (0.5828, 1.5147, 0.6535, 1.5059)),
          ("atraumatic", "full"): _cells((1.5281, 4.4303, 0.5759, 3.6648), (0.2450, 0.5859, 0.2660, 0.6673))},
}
"""Table 3.5: decoupling MIMO control at 60 and 120 bpm, e and e*."""

LEVEL_SPREAD_MM = {("sota", "partial"): 0.3, ("sota", "full"): 0.2,
                   ("atraumatic", "partial"): 1.4, ("atraumatic", "full"): 0.5}
"""Section 3.2.2, MIMO: AO level RMSE about its 35 mm target (35.0 ± 0.3 mm state of the art, ± 1.5 mm
atraumatic overall; 0.3 / 0.2 mm and 1.4 / 0.5 mm in partial / full support)."""
