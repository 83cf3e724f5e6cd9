"""The control loop: guards that give 0 V with a named bit and clear by themselves, counters, moves."""

from __future__ import annotations

import math

import pytest

from ftsm_crane_control.core import kernel
from ftsm_crane_control.core.estimation import VelocityEstimator, VelocitySource
from ftsm_crane_control.core.law import ControllerConfig, Guard, SlidingModeController
from ftsm_crane_control.core.loop import ControlLoop, LoopConfig
from ftsm_crane_control.core.reference import ReferenceKind, make_reference

DT = 1e-3


def running(**settings: object) -> ControlLoop:
    """A loop that has started a 1.5 m step from x = 0 at t = 0 and taken ten good samples."""
    loop = ControlLoop(ControllerConfig(), LoopConfig(**settings), move=(ReferenceKind.STEP, 1.5))  # type: ignore[arg-type]
    for k in range(10):
        out = loop.step(k * DT, 0.0, 0.0, 0.0, 0.0)
        assert out.guard is Guard.NONE or out.guard is Guard.SATURATED
    return loop


def good(loop: ControlLoop, t: float) -> None:
    out = loop.step(t, 0.01, 0.0, 0.0, 0.0)
    assert out.u != 0.0 and not out.guard & ~Guard.SATURATED, out


def test_the_guard_bits_are_the_kernels() -> None:
    for name in ("SATURATED", "NONFINITE_INPUT", "SINGULAR", "NONFINITE_OUTPUT", "DISABLED", "STALE", "TRACK_LIMIT",
                 "BAD_STATE", "SWING_LIMIT", "UNCONFIGURED", "STAMP_JUMP", "VELOCITY_LIMIT"):
        assert int(Guard[name]) == getattr(kernel, f"G_{name}")
    assert kernel.GUARD_COMBINATIONS == 2 * max(int(g) for g in Guard)


def test_it_is_the_law_with_the_reference_started_at_the_first_position() -> None:
    cfg = ControllerConfig()
    loop = ControlLoop(cfg, LoopConfig(), move=(ReferenceKind.TRAPEZOID, 1.0))
    law = SlidingModeController(cfg)
    ref = make_reference(ReferenceKind.TRAPEZOID, 0.2, 1.0, 0.5)
    for k in range(2000):
        t = 0.5 + k * DT
        x, th, xd, thd = 0.2 + 1e-4 * k, 0.01 * math.sin(k * 1e-2), 0.1, -0.02
        out = loop.step(t, x, th, xd, thd)
        expected = law.compute(x, th, xd, thd, *ref(t))
        assert (out.u, out.s1, out.s2, out.S, out.guard) == tuple(expected)
        assert out.x_ref == ref(t)[0]
    assert loop.counters["moves"] == 1 and loop.counters["samples"] == 2000


def test_estimated_velocities_are_the_estimators() -> None:
    loop = ControlLoop(ControllerConfig(), LoopConfig(velocity=VelocitySource.ESTIMATED, velocity_cutoff_hz=20.0))
    est = VelocityEstimator(DT, 20.0)
    law = SlidingModeController(ControllerConfig())
    last = None
    t = 0.0
    for k in range(200):
        t += DT * (1.5 if k % 3 == 0 else 1.0)  # irregular stamps: h comes from the stamps
        x = 0.3 + 0.2 * math.sin(t)
        out = loop.step(t, x, 0.0, 123.0, 456.0)  # given velocities are ignored
        h = None if last is None else t - last
        last = t
        xd = est.update(x, h)
        hold = 0.3 + 0.2 * math.sin(1.5 * DT)  # a hold at the first position
        assert out.x_ref == hold and out.u == law.compute(x, 0.0, xd, 0.0, hold).u


def test_a_state_stamped_far_in_the_future_is_refused_and_locks_nothing_out() -> None:
    loop = running()
    out = loop.step(1e6, 0.01, 0.0, 0.0, 0.0)
    assert out.u == 0.0 and out.guard == Guard.STAMP_JUMP
    for k in range(10, 20):
        good(loop, k * DT)
    c = loop.counters
    assert c["stamp_jump"] == 1 and c["missed"] == 0 and c["late"] == 0 and c["samples"] == 20


def test_a_jump_within_the_limit_counts_missed_samples() -> None:
    loop = running(stamp_jump_limit=0.5)
    good(loop, 0.409)  # 400 periods after t = 9 ms: 399 missed
    assert loop.counters["missed"] == 399 and loop.counters["late"] == 1
    assert loop.step(0.910, 0.01, 0.0, 0.0, 0.0).guard == Guard.STAMP_JUMP


@pytest.mark.parametrize("stamp", [0.009, 0.005, math.nan, math.inf])
def test_a_stamp_not_newer_is_refused_then_sane_states_run(stamp: float) -> None:
    loop = running()
    out = loop.step(stamp, 0.01, 0.0, 0.0, 0.0)
    assert out.u == 0.0 and out.guard == Guard.BAD_STATE
    good(loop, 0.010)
    assert loop.counters["samples"] == 11


@pytest.mark.parametrize(("theta", "x_dot", "theta_dot", "guard", "counter"), [
    (2.357, 0.0, 0.0, Guard.SWING_LIMIT, "swing_limit"),  # a broken potentiometer, issue 13
    (-1.2, 0.0, 0.0, Guard.SWING_LIMIT, "swing_limit"),
    (0.0, 1e6, 0.0, Guard.VELOCITY_LIMIT, "velocity_limit"),
    (0.0, -6.0, 0.0, Guard.VELOCITY_LIMIT, "velocity_limit"),
    (0.0, 0.0, 50.0, Guard.VELOCITY_LIMIT, "velocity_limit"),
    (2.357, 1e6, 0.0, Guard.SWING_LIMIT | Guard.VELOCITY_LIMIT, "swing_limit"),
])
def test_implausible_states_give_zero_and_clear_by_themselves(theta: float, x_dot: float, theta_dot: float,
                                                             guard: Guard, counter: str) -> None:
    loop = running()
    for k in range(10, 15):
        out = loop.step(k * DT, 0.01, theta, x_dot, theta_dot)
        assert out.u == 0.0 and out.guard == guard
    good(loop, 0.015)
    assert loop.counters[counter] == 5


def test_nonfinite_states_give_zero() -> None:
    loop = running()
    for k, bad in enumerate([(math.nan, 0.0), (0.0, math.nan), (math.inf, 0.0), (0.0, -math.inf)]):
        out = loop.step((10 + k) * DT, bad[0], bad[1], 0.0, 0.0)
        assert out.u == 0.0 and out.guard == Guard.NONFINITE_INPUT
    good(loop, 0.014)
    assert loop.counters["nonfinite"] == 4 and loop.counters["swing_limit"] == 0


def test_a_move_waits_for_a_plausible_position() -> None:
    loop = ControlLoop(ControllerConfig(), LoopConfig(), move=(ReferenceKind.STEP, 1.0))
    assert loop.step(0.0, math.nan, 0.0, 0.0, 0.0).guard == Guard.NONFINITE_INPUT
    assert loop.step(0.001, 0.2, 2.0, 0.0, 0.0).guard == Guard.SWING_LIMIT
    assert loop.pending == (ReferenceKind.STEP, 1.0) and math.isnan(loop.reference[0])
    out = loop.step(0.002, 0.3, 0.0, 0.0, 0.0)
    assert out.x_ref == 1.0 and loop.reference == (0.3, 1.0) and loop.pending is None and loop.moves == 1


def test_track_limits_and_disable() -> None:
    loop = running(track_min=-0.1, track_max=2.1)
    out = loop.step(0.010, 2.5, 0.0, 0.0, 0.0)
    assert out.u == 0.0 and out.guard & Guard.TRACK_LIMIT
    loop.enabled = False
    out = loop.step(0.011, 0.01, 0.0, 0.0, 0.0)
    assert out.u == 0.0 and out.guard == Guard.DISABLED and out.S != 0.0
    loop.enabled = True
    good(loop, 0.012)


def test_reset_accepts_a_restarted_clock_and_holds() -> None:
    loop = running()
    loop.reset()
    out = loop.step(0.0, 0.4, 0.0, 0.0, 0.0)
    assert out.guard is Guard.NONE and out.x_ref == 0.4 and out.u == 0.0


def test_stale_and_bad_state_are_counted() -> None:
    loop = running()
    assert loop.stale().guard == Guard.STALE and loop.bad_state().guard == Guard.BAD_STATE
    assert loop.counters["stale"] == 1 and loop.counters["bad_state"] == 1


@pytest.mark.parametrize("changes", [{"swing_limit": 0.0}, {"x_dot_limit": math.nan},
                                     {"track_min": 3.0, "track_max": 2.0}, {"stamp_jump_limit": 1e-4},
                                     {"trapezoid_t1": 4.0}])
def test_bad_settings_are_refused(changes: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        LoopConfig(**changes)  # type: ignore[arg-type]
