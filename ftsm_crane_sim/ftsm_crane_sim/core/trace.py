"""Crane signals rebuilt from the topic streams (live subscriptions or a bag). No ROS import here.

Inputs, in the order they were received (log time = receive time, ns, one clock for all streams):
  joint_states      sample time t_k [s] (header stamp), x [m], theta [rad], x_dot [m/s], theta_dot [rad/s]
  controller_state  CONTROLLER_STATE_LAYOUT, whose `stamp` names the joint state it answers
  voltage_cmd       u [V], no stamp

Alignment, the in-process simulator's convention (row k holds u_k, computed from state k and held
over [t_k, t_k+1)): x_ref, s1, s2, S and u come from the controller_state whose stamp is t_k, i.e.
the command that answered sample k (the controller publishes it with the same voltage_cmd value).
A sample without an answer holds the previous values (zero-order hold; the first are back-filled).

`u_cmd` is the voltage_cmd stream held onto the sample times by arrival: the command in force over
[t_k, t_k+1) is the last one received before sample k+1 was. It depends on the observer: a command
and the next sample can reach two subscribers in a different order (seen in a loaded lockstep run
in about one sample in ten), so the metrics use the answers, which every observer agrees on, and
`u_cmd` only tells how many commands came after the next sample (`late_commands`).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core.interface import CART_JOINT, CONTROLLER_STATE_LAYOUT, GUARD_DISABLED, SWING_JOINT
from ftsm_crane_control.core.metrics import Metrics, compute_metrics
from ftsm_crane_sim.core.simulator import CSV_COLUMNS
from ftsm_crane_sim.errors import SimError

__all__ = ["MOVE_TOLERANCE", "Trace", "TraceBuilder", "stamp_seconds"]

MOVE_TOLERANCE = 1e-9  # [m] a reference change smaller than this is rounding, not a new move

_IDX = {name: i for i, name in enumerate(CONTROLLER_STATE_LAYOUT)}
F64 = npt.NDArray[np.float64]


def stamp_seconds(sec: int, nanosec: int) -> float:
    """A builtin_interfaces/Time as float seconds (one conversion for live and bag data)."""
    return sec + nanosec * 1e-9


@dataclass(frozen=True)
class Trace:
    """Sampled signals of one run, SI units; `t` is the joint_states sample time."""

    t: F64
    x: F64
    theta: F64
    x_dot: F64
    theta_dot: F64
    u: F64
    x_ref: F64
    x_ref_dot: F64
    s1: F64
    s2: F64
    S: F64
    guard: npt.NDArray[np.int64]  # controller_state guard flags per sample
    u_cmd: F64  # voltage_cmd held onto the samples by arrival (see the module docstring) [V]
    answered: npt.NDArray[np.bool_]  # a controller_state of this sample's stamp was received

    @property
    def unmatched(self) -> int:
        """Samples without an answer (their reference and u are held from the previous one)."""
        return int((~self.answered).sum())

    @property
    def late_commands(self) -> int:
        """Samples whose answer was not yet the command in force, as this observer saw the arrivals."""
        return int((self.u_cmd != self.u).sum())

    def __len__(self) -> int:
        return len(self.t)

    def columns(self) -> dict[str, F64]:
        """The simulator's CSV columns, in its order."""
        return {name: getattr(self, name) for name in CSV_COLUMNS}

    def to_csv(self, path: str | Path) -> None:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(CSV_COLUMNS)
            for row in zip(*self.columns().values(), strict=True):
                w.writerow(f"{v:.9g}" for v in row)

    def slice(self, start: int, stop: int | None = None) -> Trace:
        sl = slice(start, stop)
        arrays = {name: getattr(self, name)[sl] for name in _ARRAY_FIELDS}
        return Trace(**arrays)

    def move_start(self) -> int:
        """Index where the last move starts: the reference leaves a hold (jumps, or starts to ramp).

        Without such a departure, the first sample the controller answered enabled (or 0). A step
        starts at the sample that carries the new target; a trapezoid at its last resting sample.
        """
        xr, vr = self.x_ref, self.x_ref_dot
        # Samples before the controller's first answer only carry back-filled values (a recording
        # that began before the controller did): no move can start there.
        answered = np.nonzero(self.answered)[0]
        lead = int(answered[0]) if len(answered) else 0
        live = ((self.guard & GUARD_DISABLED) == 0) & (np.arange(len(xr)) >= lead)
        rest = np.concatenate(([True], vr[:-1] == 0.0))
        jump = np.abs(np.diff(xr, prepend=xr[:1])) > MOVE_TOLERANCE
        departs = np.nonzero(jump & rest & live)[0]
        if len(departs):
            k = int(departs[-1])
            return k - 1 if vr[k] != 0.0 and k > lead else k
        first = np.nonzero(live)[0]
        return int(first[0]) if len(first) else 0

    def move(self) -> Trace:
        """The samples from the last move's start on (see `move_start`)."""
        return self.slice(self.move_start())

    def metrics(self) -> Metrics:
        """`compute_metrics` of this trace: start = x at its first sample, target = final reference."""
        if len(self) == 0:
            raise SimError("no joint_states samples: nothing to analyse")
        return compute_metrics(self.t, self.x, self.theta, self.x_dot, self.u, self.x_ref,
                               target=float(self.x_ref[-1]), start=float(self.x[0]))


_ARRAY_FIELDS = ("t", "x", "theta", "x_dot", "theta_dot", "u", "x_ref", "x_ref_dot", "s1", "s2", "S", "guard",
                 "u_cmd", "answered")


class TraceBuilder:
    """Collects the three streams as they arrive, then aligns them into a Trace."""

    def __init__(self, *, cart_joint: str = CART_JOINT, swing_joint: str = SWING_JOINT) -> None:
        if not cart_joint or not swing_joint or cart_joint == swing_joint:
            raise SimError(f"need two different joint names, got cart={cart_joint!r}, swing={swing_joint!r}")
        self.cart_joint = cart_joint
        self.swing_joint = swing_joint
        self._states: list[tuple[int, float, float, float, float, float]] = []
        self._commands: list[tuple[int, float]] = []
        self._ctrl: list[tuple[float, ...]] = []
        self._index: tuple[int, int] | None = None
        self._names: tuple[str, ...] = ()
        self._ctrl_array: F64 = np.empty((0, len(CONTROLLER_STATE_LAYOUT)))

    @property
    def counts(self) -> dict[str, int]:
        return {"joint_states": len(self._states), "voltage_cmd": len(self._commands),
                "controller_state": len(self._ctrl)}

    def add_joint_state(
        self, log_ns: int, stamp: float, names: Sequence[str], position: Sequence[float], velocity: Sequence[float],
    ) -> None:
        names = tuple(names)
        if names != self._names:
            try:
                self._index = (names.index(self.cart_joint), names.index(self.swing_joint))
            except ValueError:
                raise SimError(
                    f"joint_states has joints {list(names)}, not {self.cart_joint!r} and {self.swing_joint!r}; "
                    f"name the joints with --cart-joint/--swing-joint"
                ) from None
            self._names = names
        assert self._index is not None
        ic, isw = self._index
        if len(position) <= max(ic, isw):
            raise SimError(f"joint_states at t={stamp} has {len(position)} positions for joints {list(names)}")
        if len(velocity) > max(ic, isw):
            xd, thd = float(velocity[ic]), float(velocity[isw])
        else:
            xd = thd = math.nan  # filled by finite differences in build()
        self._states.append((int(log_ns), float(stamp), float(position[ic]), float(position[isw]), xd, thd))

    def add_command(self, log_ns: int, u: float) -> None:
        self._commands.append((int(log_ns), float(u)))

    def add_controller_state(self, data: Sequence[float]) -> None:
        if len(data) < len(CONTROLLER_STATE_LAYOUT):
            raise SimError(
                f"controller_state has {len(data)} values, expected {len(CONTROLLER_STATE_LAYOUT)} "
                f"({', '.join(CONTROLLER_STATE_LAYOUT)})"
            )
        self._ctrl.append(tuple(float(v) for v in data[: len(CONTROLLER_STATE_LAYOUT)]))

    def build(self) -> Trace:
        if not self._states:
            raise SimError("no joint_states samples received or recorded")
        if not self._ctrl:
            raise SimError("no controller_state messages: record the controller's controller_state topic too")
        st = np.array(self._states, dtype=float)
        log = np.array([s[0] for s in self._states], dtype=np.int64)
        t = st[:, 1]
        x, theta, x_dot, theta_dot = (st[:, i].copy() for i in range(2, 6))
        if len(t) > 1 and np.isnan(x_dot).any():
            x_dot = np.gradient(x, t)
            theta_dot = np.gradient(theta, t)
        src, answered = self._match_controller(t)
        c = self._ctrl_array
        return Trace(
            t=t, x=x, theta=theta, x_dot=x_dot, theta_dot=theta_dot, u=c[src, _IDX["u"]],
            x_ref=c[src, _IDX["x_ref"]], x_ref_dot=c[src, _IDX["x_ref_dot"]],
            s1=c[src, _IDX["s1"]], s2=c[src, _IDX["s2"]], S=c[src, _IDX["S"]],
            guard=c[src, _IDX["guard"]].astype(np.int64), u_cmd=self._hold_commands(log), answered=answered,
        )

    def _hold_commands(self, state_log: npt.NDArray[np.int64]) -> F64:
        if not self._commands:
            return np.zeros(len(state_log))
        cmds = sorted(self._commands, key=lambda c: c[0])
        cmd_log = np.array([c[0] for c in cmds], dtype=np.int64)
        cmd_u = np.array([c[1] for c in cmds], dtype=float)
        # The command in force during [sample k, sample k+1): last received before sample k+1 arrived.
        bounds = np.append(state_log[1:], np.iinfo(np.int64).max)
        idx = np.searchsorted(cmd_log, bounds, side="left") - 1
        return np.where(idx >= 0, cmd_u[np.clip(idx, 0, None)], 0.0)

    def _match_controller(self, t: F64) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.bool_]]:
        """Row of the (stamp-sorted) controller states for each sample, and which samples matched."""
        data = self._ctrl_array = np.array(sorted(self._ctrl, key=lambda r: r[0]), dtype=float)
        stamps = data[:, _IDX["stamp"]]
        steps = np.diff(t)
        tol = 0.25 * float(np.median(steps[steps > 0])) if (steps > 0).any() else 1e-6
        pos = np.clip(np.searchsorted(stamps, t), 1, max(len(stamps) - 1, 1))
        lo = np.clip(pos - 1, 0, len(stamps) - 1)
        hi = np.clip(pos, 0, len(stamps) - 1)
        nearest = np.where(np.abs(stamps[hi] - t) < np.abs(stamps[lo] - t), hi, lo)
        matched = np.abs(stamps[nearest] - t) <= tol
        if not matched.any():
            raise SimError(
                "no controller_state stamp matches a joint_states sample time; were they recorded from the same "
                "crane (namespace) and run?"
            )
        # Forward-fill unmatched samples from the previous match, back-fill the leading ones.
        last = np.maximum.accumulate(np.where(matched, np.arange(len(t)), -1))
        last[last < 0] = int(np.argmax(matched))
        return nearest[last], matched
