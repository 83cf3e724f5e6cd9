"""Overlay plots of runs on shared time axes (matplotlib, file output only)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["plot_runs", "pyplot", "save_figure", "SIGNAL_LABELS"]

SIGNAL_LABELS = {
    "x": "cart x [m]",
    "theta": "swing θ [rad]",
    "x_dot": "cart speed [m/s]",
    "theta_dot": "swing rate [rad/s]",
    "u": "voltage u [V]",
    "s1": "s1",
    "s2": "s2",
    "S": "S",
}

Run = Mapping[str, npt.NDArray[np.float64]]


def pyplot() -> Any:
    """matplotlib.pyplot on the file-only Agg backend (no display needed), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path) -> Path:
    """Lay out, write as PNG (creating the folder) and free the figure."""
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    pyplot().close(fig)
    return out


def plot_runs(
    runs: Sequence[tuple[str, Run]],
    path: str | Path,
    *,
    signals: Sequence[str] = ("x", "theta", "u", "S"),
    title: str | None = None,
    reference: bool = True,
    xlim: tuple[float, float] | None = None,
) -> Path:
    """One subplot per signal, one line per run; `x` also shows each run's x_ref dashed."""
    fig, axes = pyplot().subplots(len(signals), 1, sharex=True, figsize=(8, 2.0 + 1.8 * len(signals)), squeeze=False)
    for ax, name in zip(axes[:, 0], signals, strict=False):
        for label, run in runs:
            if name not in run:
                continue
            (line,) = ax.plot(run["t"], run[name], label=label, lw=1.2)
            if name == "x" and reference and "x_ref" in run:
                ax.plot(run["t"], run["x_ref"], ls="--", lw=0.8, color=line.get_color())
        ax.set_ylabel(SIGNAL_LABELS.get(name, name))
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize="small")
    axes[-1, 0].set_xlabel("t [s]")
    if xlim is not None:
        axes[-1, 0].set_xlim(*xlim)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
