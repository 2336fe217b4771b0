"""HeartMate 3 model (thesis eqs. 2.2-2.5, Table 2.2) against values computed by hand from the table."""

import pytest

from app.engine.physiology.pump import HEARTMATE3, flow_step_m3_s, periphery_loss_Pa, static_head_Pa
from app.units import lmin_to_m3s, pa_to_mmhg, rpm_to_hz


def head_mmHg(n_rpm, q_L_min):
    return pa_to_mmhg(static_head_Pa(HEARTMATE3, rpm_to_hz(n_rpm), lmin_to_m3s(q_L_min)))


@pytest.mark.parametrize("n_rpm, q_L_min, expected_mmHg", [
    # a n² − R1 n Q − R2 Q² with Table 2.2: 3.458e-6·4450² + 7.295e-4·4450·2.3 − 2.245·2.3² = 64.07
    (4450.0, 2.3, 64.07),
    # 3.458e-6·5450² + 7.295e-4·5450·4.6 − 2.245·4.6² = 73.50
    (5450.0, 4.6, 73.50),
])
def test_static_head_at_the_thesis_operating_points(n_rpm, q_L_min, expected_mmHg):
    assert head_mmHg(n_rpm, q_L_min) == pytest.approx(expected_mmHg, abs=0.01)


def test_recirculation_branch_below_q_inf():
    n_rpm = 4450.0
    q_inf = 2.596e-4 * n_rpm  # L/min, eq. 2.4
    # shut-off head: a n² + R_rec q_inf² (eq. 2.3 at Q = 0)
    assert head_mmHg(n_rpm, 0.0) == pytest.approx(3.458e-6 * n_rpm**2 + 3.580 * q_inf**2, abs=1e-3)
    q = 0.5 * q_inf
    without_rec = 3.458e-6 * n_rpm**2 + 7.295e-4 * n_rpm * q - 2.245 * q**2
    assert head_mmHg(n_rpm, q) == pytest.approx(without_rec + 3.580 * (q - q_inf) ** 2, abs=1e-3)
    # the branch vanishes continuously at q_inf and is absent above it
    assert head_mmHg(n_rpm, q_inf * (1 - 1e-9)) == pytest.approx(head_mmHg(n_rpm, q_inf * (1 + 1e-9)), abs=1e-6)


def test_periphery_loss_is_quadratic_and_opposes_the_flow():
    loss = pa_to_mmhg(periphery_loss_Pa(HEARTMATE3, lmin_to_m3s(4.6)))
    assert loss == pytest.approx(0.1244 * 4.6**2, abs=1e-4)  # 2.632 mmHg
    assert pa_to_mmhg(periphery_loss_Pa(HEARTMATE3, lmin_to_m3s(-4.6))) == pytest.approx(-loss)


def test_flow_step_settles_on_the_static_operating_point():
    n_Hz = rpm_to_hz(5450.0)
    q_design = lmin_to_m3s(4.6)
    head = static_head_Pa(HEARTMATE3, n_Hz, q_design) - periphery_loss_Pa(HEARTMATE3, q_design)
    q = 0.0
    for _ in range(4000):  # 2 s at 0.5 ms
        q = flow_step_m3_s(HEARTMATE3, n_Hz, q, head, 0.5e-3)
    assert q == pytest.approx(q_design, rel=1e-6)
