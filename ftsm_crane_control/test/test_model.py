"""The crane model against an independent, numerically differentiated Lagrangian."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from ftsm_crane_control.core.model import CraneParams, accelerations, crane_terms

P = CraneParams()


def lagrangian(p: CraneParams, q: np.ndarray, qd: np.ndarray) -> float:
    """T - V of cart + point-mass payload, written from positions, not from the paper."""
    x, th = q
    xd, thd = qd
    vx = xd + p.l * math.cos(th) * thd  # payload velocity, horizontal
    vy = p.l * math.sin(th) * thd  # vertical (payload height -l cos th)
    kinetic = 0.5 * p.mc * xd**2 + 0.5 * p.mp * (vx**2 + vy**2)
    potential = -p.mp * p.g * p.l * math.cos(th)
    return kinetic - potential


def euler_lagrange_accel(p: CraneParams, q: np.ndarray, qd: np.ndarray, Q: np.ndarray, h: float = 1e-4) -> np.ndarray:
    """Solve d/dt dL/dqd - dL/dq = Q for qdd by central finite differences of L."""
    def L(qq: np.ndarray, vv: np.ndarray) -> float:
        return lagrangian(p, qq, vv)

    n = 2
    M = np.zeros((n, n))
    Cq = np.zeros((n, n))  # d2L / dqd_i dq_j
    dLdq = np.zeros(n)
    E = np.eye(n)
    for i in range(n):
        dLdq[i] = (L(q + h * E[i], qd) - L(q - h * E[i], qd)) / (2 * h)
        for j in range(n):
            M[i, j] = (L(q, qd + h * E[i] + h * E[j]) - L(q, qd + h * E[i] - h * E[j])
                       - L(q, qd - h * E[i] + h * E[j]) + L(q, qd - h * E[i] - h * E[j])) / (4 * h * h)
            Cq[i, j] = (L(q + h * E[j], qd + h * E[i]) - L(q - h * E[j], qd + h * E[i])
                        - L(q + h * E[j], qd - h * E[i]) + L(q - h * E[j], qd - h * E[i])) / (4 * h * h)
    return np.linalg.solve(M, Q + dLdq - Cq @ qd)


STATES = [
    (0.0, 0.0, 0.0, 0.0),
    (0.3, 0.2, 0.5, -0.7),
    (1.1, -0.6, -1.2, 2.0),
    (-0.4, 1.2, 0.9, 0.3),
]


@pytest.mark.parametrize("x, th, xd, thd", STATES)
@pytest.mark.parametrize("u", [0.0, 3.0, -7.5])
@pytest.mark.parametrize("params", [P, CraneParams(l=0.8, mp=1.2), CraneParams(mc=5.0, kT=0.1)])
def test_f_and_b_match_the_lagrangian(
    x: float, th: float, xd: float, thd: float, u: float, params: CraneParams
) -> None:
    f1, f2, b1, b2 = crane_terms(params, th, xd, thd)
    force = params.a * u - params.c * xd  # motor force on the cart
    expected = euler_lagrange_accel(params, np.array([x, th]), np.array([xd, thd]), np.array([force, 0.0]))
    assert_allclose([f1 + b1 * u, f2 + b2 * u], expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("x, th, xd, thd", STATES)
def test_accelerations_with_torque_match_the_lagrangian(x: float, th: float, xd: float, thd: float) -> None:
    expected = euler_lagrange_accel(P, np.array([x, th]), np.array([xd, thd]), np.array([1.3, -0.4]))
    assert_allclose(accelerations(P, th, xd, thd, 1.3, -0.4), expected, rtol=1e-5, atol=1e-5)


def test_motor_constants_give_the_documented_gains() -> None:
    assert P.a == pytest.approx(6.25)  # N/V
    assert P.c == pytest.approx(31.25)  # N s/m


def test_b1_and_b2_at_rest_have_opposite_signs() -> None:
    # Pushing the cart forward swings the payload backwards.
    _, _, b1, b2 = crane_terms(P, 0.0, 0.0, 0.0)
    assert b1 > 0 > b2
    assert b1 == pytest.approx(-b2)


@pytest.mark.parametrize(
    "name, value", [("mp", 0.0), ("l", -1.0), ("g", float("nan")), ("Ra", float("inf")), ("mc", "2")]
)
def test_bad_crane_parameters_are_refused_by_name(name: str, value: object) -> None:
    with pytest.raises(ValueError, match=name):
        CraneParams(**{name: value})  # type: ignore[arg-type]


def test_replace_refuses_unknown_names() -> None:
    with pytest.raises(ValueError, match="rope"):
        P.replace(rope=1.0)
    assert P.replace(l=0.8).l == 0.8
