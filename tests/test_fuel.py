"""VT-Micro against values computed by hand from the Ahn et al. (2002) coefficients."""

import math

import numpy as np
import pytest

from mixedplatoon.fuel import K_ACCEL, K_DECEL, cruise_fuel, excess_fuel, vt_micro
from mixedplatoon.units import ACCEL_MAX_MPS2, FREE_FLOW_SPEED_MPS


def _by_hand(v_kmh, a_kmhs):
    k = K_ACCEL if a_kmhs >= 0 else K_DECEL
    total = 0.0
    for i in range(4):
        for j in range(4):
            total += k[i][j] * v_kmh**i * a_kmhs**j
    return math.exp(total) * 1000.0


def test_idle_is_exp_of_k00():
    # exp(-7.73452) L/s = 0.43746 ml/s
    assert vt_micro(0.0, 0.0) == pytest.approx(math.exp(-7.73452) * 1000, rel=1e-12)
    assert vt_micro(0.0, 0.0) == pytest.approx(0.437, abs=5e-4)


def test_cruise_54_kmh():
    # -7.73452 + 0.02799*54 - 0.0002228*54^2 + 1.09e-6*54^3 = -6.70110... -> 1.2295 ml/s
    expo = -7.73452 + 0.02799 * 54 - 0.0002228 * 54**2 + 1.09e-6 * 54**3
    assert vt_micro(15.0, 0.0) == pytest.approx(math.exp(expo) * 1000, rel=1e-12)
    assert vt_micro(15.0, 0.0) == pytest.approx(1.23, abs=5e-3)


@pytest.mark.parametrize(
    "v_mps,a_mps2", [(10.0, 1.0), (8.0, 0.3), (8.0, -0.3), (20.0, -2.0), (5.0, 3.0), (30.0, 0.5)]
)
def test_accelerating_and_decelerating_points(v_mps, a_mps2):
    assert vt_micro(v_mps, a_mps2) == pytest.approx(_by_hand(v_mps * 3.6, a_mps2 * 3.6), rel=1e-12)


def test_one_accelerating_point_written_out():
    # v = 36 km/h, a = 3.6 km/h/s with K_acc, term by term.
    v, a = 36.0, 3.6
    rows = [
        -7.73452 + 0.22946 * a - 0.00561 * a**2 + 9.773e-05 * a**3,
        0.02799 + 0.0068 * a - 0.00077221 * a**2 + 8.38e-06 * a**3,
        -0.0002228 - 4.402e-05 * a + 7.90e-07 * a**2 + 8.17e-07 * a**3,
        1.09e-06 + 4.80e-08 * a + 3.27e-08 * a**2 - 7.79e-09 * a**3,
    ]
    expo = rows[0] + rows[1] * v + rows[2] * v**2 + rows[3] * v**3
    assert vt_micro(10.0, 1.0) == pytest.approx(math.exp(expo) * 1000, rel=1e-12)


def test_vectorised_and_clipped():
    v = np.array([0.0, 10.0, 100.0, -5.0])
    a = np.array([0.0, 9.0, 0.0, 0.0])
    out = vt_micro(v, a)
    assert out.shape == (4,)
    assert out[1] == pytest.approx(vt_micro(10.0, ACCEL_MAX_MPS2))  # a clipped to a_max
    assert out[2] == pytest.approx(vt_micro(FREE_FLOW_SPEED_MPS, 0.0))  # v clipped to v_f
    assert out[3] == pytest.approx(vt_micro(0.0, 0.0))  # v clipped to 0
    grid = vt_micro(np.linspace(0, 30, 7)[:, None], np.linspace(-3, 3, 5)[None, :])
    assert grid.shape == (7, 5)


def test_excess_fuel_zero_at_cruise_and_sign():
    assert excess_fuel(12.0, 0.0) == 0.0
    assert excess_fuel(12.0, 1.0) > 0
    assert excess_fuel(12.0, -1.0) < 0


def test_each_element_gets_its_own_branch_and_cruise_is_a_zero():
    # one array mixing a >= 0 and a < 0: every element as computed by hand with its matrix
    v = np.array([[3.0, 8.0, 12.0], [20.0, 25.0, 0.5]])
    a = np.array([[0.0, -0.3, 1.2], [-2.0, 0.4, -2.5]])  # inside [a_min, a_max]: not clipped
    out = vt_micro(v, a)
    for i, j in np.ndindex(v.shape):
        assert out[i, j] == pytest.approx(_by_hand(v[i, j] * 3.6, a[i, j] * 3.6), rel=1e-12)
    speeds = np.linspace(-2.0, 40.0, 43)
    assert np.array_equal(cruise_fuel(speeds), vt_micro(speeds, 0.0))  # the same numbers
    assert cruise_fuel(15.0) == pytest.approx(_by_hand(54.0, 0.0), rel=1e-12)
