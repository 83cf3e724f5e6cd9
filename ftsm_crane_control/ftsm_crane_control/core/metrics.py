"""Performance figures of one run, from sampled signals (SI units, t in s).

settling_time: time from the move's start until x last leaves the band |x - target| <= 2 % of
the move (NaN if it is outside at the end); residual_swing: max |theta| after settling.
ise = 0.5 int (e_x^2 + theta^2) dt and itse = 0.5 int t e_x^2 dt + 0.5 int t theta^2 dt (eq. 35),
with e_x = x - x_ref, integrated by the trapezoidal rule. Also iae = int (|e_x| + |theta|) dt;
overshoot: how far x goes beyond the target in the direction of the move from `start` (default:
where the cart starts), 0 if never, and for a hold (no move) the largest |x - target|;
control_effort = int u^2 dt; chattering = sum |u_k+1 - u_k|, the total variation of u.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.errors import ControlError

__all__ = ["Metrics", "compute_metrics", "SETTLING_BAND"]

SETTLING_BAND = 0.02  # fraction of the move

Array = npt.ArrayLike


@dataclass(frozen=True)
class Metrics:
    settling_time: float  # [s]
    peak_speed: float  # [m/s]
    peak_swing: float  # [rad]
    residual_swing: float  # [rad]
    peak_voltage: float  # [V]
    final_error: float  # x(end) - target [m]
    ise: float
    itse: float
    # Added later, with defaults so that older callers that build Metrics by hand keep working.
    iae: float = math.nan  # [m s + rad s]
    overshoot: float = math.nan  # [m]
    control_effort: float = math.nan  # [V^2 s]
    chattering: float = math.nan  # total variation of u [V]

    def as_dict(self) -> dict[str, float | None]:
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}


def _integral(y: npt.NDArray[np.float64], t: npt.NDArray[np.float64]) -> float:
    return float(np.trapezoid(y, t)) if len(t) > 1 else 0.0


def compute_metrics(
    t: Array, x: Array, theta: Array, x_dot: Array, u: Array, x_ref: Array,
    *, target: float | None = None, start: float | None = None,
) -> Metrics:
    """Metrics of one move; target and start default to the last and first reference values."""
    t_ = np.asarray(t, dtype=float)
    x_ = np.asarray(x, dtype=float)
    th = np.asarray(theta, dtype=float)
    xd = np.asarray(x_dot, dtype=float)
    u_ = np.asarray(u, dtype=float)
    xr = np.asarray(x_ref, dtype=float)
    n = len(t_)
    if n == 0 or any(len(a) != n for a in (x_, th, xd, u_, xr)):
        raise ControlError("metrics need non-empty signals of equal length")
    tgt = float(xr[-1]) if target is None else float(target)
    x0 = float(xr[0]) if start is None else float(start)
    band = SETTLING_BAND * abs(tgt - x0) if tgt != x0 else SETTLING_BAND * max(abs(tgt), 1e-3)
    outside = np.nonzero(np.abs(x_ - tgt) > band)[0]
    tr = t_ - t_[0]
    if len(outside) == 0:
        ts, after = 0.0, np.ones(n, dtype=bool)
    elif outside[-1] == n - 1:
        ts, after = math.nan, np.zeros(n, dtype=bool)
    else:
        ts = float(tr[outside[-1] + 1])
        after = np.arange(n) > outside[-1]
    ex = x_ - xr
    origin = float(x_[0]) if start is None else x0
    if tgt != origin:
        overshoot = max(0.0, float(np.max((x_ - tgt) * math.copysign(1.0, tgt - origin))))
    else:
        overshoot = float(np.max(np.abs(x_ - tgt)))
    return Metrics(
        settling_time=ts,
        peak_speed=float(np.max(np.abs(xd))),
        peak_swing=float(np.max(np.abs(th))),
        residual_swing=float(np.max(np.abs(th[after]))) if after.any() else math.nan,
        peak_voltage=float(np.max(np.abs(u_))),
        final_error=float(x_[-1] - tgt),
        ise=0.5 * _integral(ex**2 + th**2, tr),
        itse=0.5 * _integral(tr * ex**2, tr) + 0.5 * _integral(tr * th**2, tr),
        iae=_integral(np.abs(ex) + np.abs(th), tr),
        overshoot=overshoot,
        control_effort=_integral(u_**2, tr),
        chattering=float(np.sum(np.abs(np.diff(u_)))),
    )
