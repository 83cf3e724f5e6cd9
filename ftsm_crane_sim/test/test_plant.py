"""Plant physics: invariants, an independent integrator, and the non-ideal input chain."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from ftsm_crane_control.core.model import CraneParams, accelerations
from ftsm_crane_sim.core.plant import Plant, PlantOptions, PlantState

P = CraneParams()


def test_energy_is_conserved_without_input_back_emf_or_friction() -> None:
    plant = Plant(P, PlantOptions(back_emf=False), state=PlantState(x_dot=0.4, theta=0.5, theta_dot=-0.3))
    e0 = plant.energy()
    energies = []
    for _ in range(10_000):  # 10 s
        plant.step(0.0)
        energies.append(plant.energy())
    assert max(abs(e - e0) for e in energies) < 1e-7 * e0


def test_back_emf_and_friction_only_dissipate() -> None:
    for opts in (PlantOptions(), PlantOptions(back_emf=False, friction=True), PlantOptions(swing_damping=0.05)):
        plant = Plant(P, opts, state=PlantState(x_dot=0.5, theta=0.3))
        e0 = last = plant.energy()
        for _ in range(3000):
            plant.step(0.0)
            e = plant.energy()
            assert e <= last + 1e-6 * e0  # never gains more than the integrator's own error
            last = e
        assert last < 0.999 * e0


def test_small_swing_period_on_a_free_cart() -> None:
    # Free cart (no motor drag): the swing frequency is sqrt(g (mc + mp) / (mc l)).
    plant = Plant(P, PlantOptions(back_emf=False), state=PlantState(theta=0.01))
    t, th = [], []
    for k in range(6000):
        plant.step(0.0)
        t.append((k + 1) * 1e-3)
        th.append(plant.state.theta)
    th_a = np.array(th)
    crossings = np.nonzero((th_a[:-1] > 0) & (th_a[1:] <= 0))[0]
    # interpolate the downward zero crossings
    tc = [t[i] + (t[i + 1] - t[i]) * th_a[i] / (th_a[i] - th_a[i + 1]) for i in crossings]
    period = float(np.mean(np.diff(tc)))
    expected = 2 * math.pi / math.sqrt(P.g * (P.mc + P.mp) / (P.mc * P.l))
    assert period == pytest.approx(expected, rel=1e-4)


def test_rk4_with_zero_order_hold_matches_an_adaptive_solver() -> None:
    plant = Plant(P, PlantOptions(), substeps=2, state=PlantState(theta=0.1))
    u_seq = [8.0 * math.sin(0.7 * k * 1e-2) for k in range(300)]

    def rhs(_t: float, y: list[float], u: float) -> list[float]:
        x, th, xd, thd = y
        xdd, thdd = accelerations(P, th, xd, thd, P.a * u - P.c * xd)
        return [xd, thd, xdd, thdd]

    y = [0.0, 0.1, 0.0, 0.0]
    for u in u_seq:  # 10 ms per held input
        sol = solve_ivp(rhs, (0.0, 0.01), y, args=(u,), rtol=1e-11, atol=1e-12, method="DOP853")
        y = list(sol.y[:, -1])
        for _ in range(10):
            plant.step(u)
    st = plant.state
    assert_allclose([st.x, st.theta, st.x_dot, st.theta_dot], y, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize(
    "u, expected",
    [(0.4, 0.0), (-0.49, 0.0), (0.5, 0.5), (-2.0, -2.0), (12.0, 10.0), (-30.0, -10.0), (math.nan, 0.0)],
)
def test_deadband_and_saturation_follow_eq_36(u: float, expected: float) -> None:
    assert Plant(P, PlantOptions(deadband=0.5)).motor_voltage(u) == pytest.approx(expected)


def test_deadband_slopes_apply_per_direction() -> None:
    plant = Plant(P, PlantOptions(deadband=1.0, deadband_gain_pos=0.9, deadband_gain_neg=1.1))
    assert plant.motor_voltage(2.0) == pytest.approx(1.8)
    assert plant.motor_voltage(-2.0) == pytest.approx(-2.2)


def test_dac_quantises_to_its_lsb_and_keeps_zero() -> None:
    plant = Plant(P, PlantOptions(dac_bits=12))
    lsb = 20.0 / 4096
    assert plant.motor_voltage(0.0) == 0.0
    v = plant.motor_voltage(1.2345)
    assert abs(v - 1.2345) <= lsb / 2 and (v / lsb) == pytest.approx(round(v / lsb))
    assert plant.motor_voltage(11.0) == pytest.approx(2047 * lsb)


def test_stiction_holds_the_cart_below_the_breakaway_force_and_releases_above() -> None:
    opts = PlantOptions(friction=True, back_emf=False)
    a = P.a
    held = Plant(P, opts)
    for _ in range(2000):
        held.step(0.6 * opts.friction_fc / a)  # 60 % of the Coulomb level
    assert abs(held.state.x) < 2 * opts.friction_fs / opts.friction_sigma0  # only bristle deflection
    moved = Plant(P, opts)
    for _ in range(2000):
        moved.step(3.0 * opts.friction_fs / a)
    assert moved.state.x > 0.05


@pytest.mark.parametrize("dt", [1e-3, 5e-3, 2e-2])
def test_lugre_bristle_state_stays_bounded_at_coarse_steps(dt: float) -> None:
    opts = PlantOptions(friction=True)
    plant = Plant(P, opts, dt=dt)
    for k in range(int(5.0 / dt)):
        plant.step(6.0 * math.sin(2.0 * k * dt))  # repeated reversals through zero speed
        st = plant.state
        assert all(map(math.isfinite, (st.x, st.theta, st.x_dot, st.theta_dot, st.z)))
        assert abs(st.z) <= opts.friction_fs / opts.friction_sigma0 * (1 + 1e-9)


def test_disturbance_pulse_moves_the_cart_only_while_it_acts() -> None:
    opts = PlantOptions(back_emf=False, cart_disturbance=10.0, disturbance_start=0.1, disturbance_duration=0.1)
    plant = Plant(P, opts)
    for _ in range(100):
        plant.step(0.0)
    assert plant.state.x_dot == 0.0
    for _ in range(100):
        plant.step(0.0)
    # momentum gained: impulse / total mass (the swing exchanges momentum but not its sum)
    p_total = (P.mc + P.mp) * plant.state.x_dot + P.mp * P.l * math.cos(plant.state.theta) * plant.state.theta_dot
    assert p_total == pytest.approx(10.0 * 0.1, rel=1e-6)


@pytest.mark.parametrize(
    "changes, message",
    [({"friction_fc": 0.0}, "friction_fc"), ({"deadband": -1.0}, "deadband"), ({"friction_fs": 0.1}, "friction_fs"),
     ({"dac_bits": 3.5}, "dac_bits"), ({"u_sat": math.inf}, "u_sat")],
)
def test_bad_plant_options_are_refused(changes: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PlantOptions(**changes)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="substeps"):
        Plant(P, substeps=0)
