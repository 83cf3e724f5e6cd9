"""What Singh & Ha report (paper notes, section 4) as numbers: one table for tests, demo and reproduce.

Each figure keeps the paper's value and words and the band this project accepts as agreeing with
them. Where a test of this project has always set the band (the 1.5 m step: settling 3-4 s, peak
speed 0.9-1.4 m/s, peak swing 0.2-0.35 rad, peak voltage 6-10 V; residual swing 1e-4-0.02 rad),
that band is kept; for the other "about" figures the band is ABOUT = +-20 % of the paper's value,
the project's reading of "about". `verdict` turns a measured value into the sentence a report
prints, so no report says more than its numbers.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = ["Claim", "PaperFigure", "PAPER", "ABOUT", "verdict", "relative"]

ABOUT = 0.2  # "about X" without a band of its own: within +-20 % of X


class Claim(enum.Enum):
    ABOUT = "about"  # a value, with a band
    BELOW = "below"  # an upper limit
    RANGE = "range"  # values between lo and hi


@dataclass(frozen=True)
class PaperFigure:
    source: str  # where in the paper: "Fig. 3", "Table 3 (experiment)"
    quantity: str
    value: float  # the paper's number [unit]
    unit: str
    text: str  # the paper's words
    lo: float  # band accepted as agreement [unit]
    hi: float
    claim: Claim = Claim.ABOUT

    @property
    def band(self) -> tuple[float, float]:
        return self.lo, self.hi

    def agrees(self, measured: float) -> bool:
        return math.isfinite(measured) and self.lo <= measured <= self.hi


def _about(source: str, quantity: str, value: float, unit: str, band: tuple[float, float] | None = None,
           text: str | None = None) -> PaperFigure:
    lo, hi = band if band is not None else (value * (1 - ABOUT), value * (1 + ABOUT))
    return PaperFigure(source, quantity, value, unit, text or f"about {value:g} {unit}", lo, hi)


PAPER: dict[str, PaperFigure] = {
    # Simulation, 1.5 m step, Table 1 gains (Fig. 3, 4)
    "step.settling_time": _about("Fig. 3", "cart settling (2 %)", 3.5, "s", (3.0, 4.0)),
    "step.peak_speed": _about("Fig. 3", "peak cart speed", 1.0, "m/s", (0.9, 1.4)),
    "step.peak_swing": _about("Fig. 3", "peak swing", 0.3, "rad", (0.2, 0.35)),
    "step.swing_gone": _about("Fig. 3", "swing gone by (last |θ| > 0.01 rad)", 3.0, "s"),
    "step.peak_voltage": _about("Fig. 4", "peak voltage", 8.0, "V", (6.0, 10.0)),
    # Robustness (Fig. 5): the controller's model keeps l = 1 m, mp = 2.24 kg
    "rope_0.8.peak_swing": _about("Fig. 5a", "peak swing with the plant's rope at l = 0.8 m", 0.5, "rad",
                                  text="up to 0.5 rad"),
    # Deadband (Fig. 6)
    "deadband.residual_swing": _about("Fig. 6", "residual swing (max |θ| after 6 s) with a deadband", 0.005,
                                      "rad", (1e-4, 0.02)),
    # FTSM vs TSM vs SMC (Fig. 7, Tables 1 and 2)
    "ftsm.settling_time": _about("Fig. 7", "FTSM cart settling", 3.5, "s", (3.0, 4.0)),
    "tsm.settling_time": _about("Fig. 7", "TSM cart settling", 4.5, "s"),
    "smc.settling_time": _about("Fig. 7", "SMC cart settling", 5.0, "s"),
    # Experiment, Table 3 trapezoid (simulated here)
    "trapezoid.peak_swing": PaperFigure("Table 3 (experiment)", "trapezoid: peak swing", math.radians(3.0), "rad",
                                        "below 3°", 0.0, math.radians(3.0), Claim.BELOW),
    "trapezoid.voltage": PaperFigure("Table 3 (experiment)", "trapezoid: voltage", 4.0, "V", "between -2 and 4 V",
                                     -2.0, 4.0, Claim.RANGE),
}


def relative(measured: float, reference: float) -> str:
    """`measured` against `reference` in words: "12 % more", "38 % less", "the same"."""
    if reference == 0.0 or not math.isfinite(measured):
        return "not comparable"
    pct = 100.0 * (measured - reference) / abs(reference)
    if abs(pct) < 0.5:
        return "the same"
    return f"{abs(pct):.0f} % {'more' if pct > 0 else 'less'}"


def verdict(fig: PaperFigure, measured: float, *, low: float | None = None) -> str:
    """Agreement with the paper in words, from the value: "agrees (4 % less)" or "differs: 38 % less
    than 0.5 rad (band 0.4-0.6 rad)". For a RANGE figure `low` is the measured minimum."""
    if not math.isfinite(measured):
        return "no value (did not settle)"
    if fig.claim is Claim.BELOW:
        return "agrees (below)" if fig.agrees(measured) else f"differs: {relative(measured, fig.hi)} than {fig.text}"
    if fig.claim is Claim.RANGE:
        lo_ok = low is None or low >= fig.lo
        return "agrees (within)" if lo_ok and measured <= fig.hi else "differs: outside the paper's range"
    rel = relative(measured, fig.value)
    if fig.agrees(measured):
        return f"agrees ({rel})"
    return f"differs: {rel} than {fig.value:g} {fig.unit} (band {fig.lo:g}-{fig.hi:g} {fig.unit})"
