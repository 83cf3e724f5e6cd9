"""`ftsm-crane animate RUN --out FILE.gif`: the cart, rope and payload moving, with x_ref and u.

RUN is a simulator CSV (`ftsm-crane simulate --csv`) or a rosbag2 bag (directory or its .mcap/.db3
file; its last move unless --whole), read as `compare` reads runs. Top: the crane seen from the
side (payload at x + l sin theta, l from the simulator's parameter file), the reference x_ref as a
marker on the rail. Bottom: u over the run with a cursor. GIF through Pillow (it comes with
matplotlib); MP4 where ffmpeg is on PATH.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_sim.core.config import CRANE_PREFIX, SIM_SCHEMA
from ftsm_crane_sim.errors import SimError
from ftsm_crane_sim.tools.plotting import pyplot
from ftsm_crane_sim.tools.runs import Run, load_run
from ftsm_crane_sim.tools.setup_run import default_sim_params

__all__ = ["register", "run", "AnimationOptions", "animate", "frame_times", "MAX_FRAMES"]

MAX_FRAMES = 20_000  # beyond this a GIF is hundreds of MB: shorten --duration or lower --fps
FORMATS = (".gif", ".mp4")


@dataclass(frozen=True)
class AnimationOptions:
    fps: int = 25  # frames per second of the video
    speed: float = 1.0  # run seconds per video second
    duration: float | None = None  # run time shown [s]; None = the whole run
    rope_length: float = 1.0  # [m]
    dpi: int = 80

    def __post_init__(self) -> None:
        if isinstance(self.fps, bool) or not isinstance(self.fps, int) or not 1 <= self.fps <= 100:
            raise SimError(f"--fps must be a whole number from 1 to 100, got {self.fps!r}")
        for name in ("speed", "rope_length"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise SimError(f"--{name.replace('_', '-')} must be a positive number, got {v!r}")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0.0):
            raise SimError(f"--duration must be a positive number of seconds, got {self.duration!r}")
        if not 10 <= self.dpi <= 600:
            raise SimError(f"--dpi must be between 10 and 600, got {self.dpi}")


def frame_times(run: Run, opts: AnimationOptions) -> np.ndarray:
    """Run time [s] of each frame: one every speed/fps seconds, from 0 to the end shown (inclusive)."""
    end = float(run.t[-1]) if opts.duration is None else min(opts.duration, float(run.t[-1]))
    step = opts.speed / opts.fps
    n = math.floor(end / step + 1e-9) + 1
    if n > MAX_FRAMES:
        raise SimError(f"{n} frames ({end:g} s at {opts.fps:g} fps, speed {opts.speed:g}) is more than "
                         f"{MAX_FRAMES}; shorten --duration, lower --fps or raise --speed")
    return np.arange(n) * step


def _writer(out: Path, fps: int) -> Any:
    from matplotlib import animation

    if out.suffix.lower() == ".gif":
        return animation.PillowWriter(fps=fps)
    if out.suffix.lower() == ".mp4":
        if not animation.writers.is_available("ffmpeg"):
            raise SimError(f"{out}: writing MP4 needs ffmpeg on PATH, which is not there; write a .gif instead")
        return animation.FFMpegWriter(fps=fps)
    raise SimError(f"--out must end in {' or '.join(FORMATS)}, got {out.name!r}")


def animate(run: Run, out: str | Path, opts: AnimationOptions) -> int:
    """Write the animation of `run` to `out` (.gif or .mp4); returns the number of frames."""
    from matplotlib import animation
    from matplotlib.patches import Circle, Rectangle

    out = Path(out)
    writer = _writer(out, opts.fps)
    if not out.parent.is_dir():
        raise SimError(f"cannot write {out}: directory {out.parent} does not exist")
    times = frame_times(run, opts)
    x, th, xr = (np.interp(times, run.t, v) for v in (run.x, run.theta, run.x_ref))
    u = np.interp(times, run.t, run.u)
    l = opts.rope_length  # noqa: E741
    px, py = x + l * np.sin(th), -l * np.cos(th)

    plt = pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), gridspec_kw={"height_ratios": [2, 1]})
    lo = min(float(run.x.min()), float(run.x_ref.min()), float(px.min())) - 0.3
    hi = max(float(run.x.max()), float(run.x_ref.max()), float(px.max())) + 0.3
    top.set_xlim(lo, hi)
    top.set_ylim(-1.25 * l, 0.3)
    top.set_aspect("equal")
    top.set_xlabel("x [m]")
    top.set_yticks([])
    fig.suptitle(run.label)
    top.axhline(0.0, color="0.5", lw=3, zorder=1)  # the rail
    cart_w, cart_h = 0.2, 0.1
    cart = Rectangle((x[0] - cart_w / 2, -cart_h / 2), cart_w, cart_h, color="tab:blue", zorder=3)
    top.add_patch(cart)
    rope, = top.plot([x[0], px[0]], [0.0, py[0]], color="k", lw=1.5, zorder=2)
    payload = Circle((px[0], py[0]), 0.05, color="tab:orange", zorder=4)
    top.add_patch(payload)
    ref, = top.plot([xr[0]], [0.12], marker="v", color="tab:red", ms=10, ls="", label="x_ref")
    top.legend(loc="lower left")
    clock = top.set_title(" ", fontsize="medium", family="monospace")

    shown = run.t <= times[-1] + 1e-12
    bottom.plot(run.t[shown], run.u[shown], color="tab:purple", lw=1)
    bottom.set_xlim(0.0, max(float(times[-1]), 1e-3))
    bottom.set_xlabel("t [s]")
    bottom.set_ylabel("u [V]")
    bottom.grid(True, alpha=0.3)
    cursor = bottom.axvline(0.0, color="k", lw=1)
    dot, = bottom.plot([0.0], [u[0]], "o", color="tab:purple")
    fig.tight_layout()

    def draw(k: int) -> list[Any]:
        cart.set_x(x[k] - cart_w / 2)
        rope.set_data([x[k], px[k]], [0.0, py[k]])
        payload.set_center((px[k], py[k]))
        ref.set_data([xr[k]], [0.12])
        clock.set_text(f"t = {times[k]:.2f} s   x = {x[k]:.3f} m   θ = {th[k]:+.3f} rad   u = {u[k]:+.2f} V")
        cursor.set_xdata([times[k], times[k]])
        dot.set_data([times[k]], [u[k]])
        return [cart, rope, payload, ref, clock, cursor, dot]

    movie = animation.FuncAnimation(fig, draw, frames=len(times), blit=False, repeat=False)
    try:
        movie.save(out, writer=writer, dpi=opts.dpi)
    except OSError as exc:
        raise SimError(f"cannot write {out}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
    return len(times)


def _rope_length(args: argparse.Namespace) -> float:
    if args.rope_length is not None:
        return float(args.rope_length)
    sim = SIM_SCHEMA.read_file(args.sim_params) if args.sim_params else default_sim_params()
    return CraneParams.from_mapping(sim, prefix=CRANE_PREFIX).l


def run(args: argparse.Namespace) -> int:
    opts = AnimationOptions(fps=args.fps, speed=args.speed, duration=args.duration,
                            rope_length=_rope_length(args), dpi=args.dpi)
    _writer(args.out, opts.fps)  # a bad --out is refused before the run is read
    crane_run = load_run(args.run, whole=args.whole, namespace=args.namespace)
    frames = animate(crane_run, args.out, opts)
    print(f"wrote {args.out}: {frames} frames at {opts.fps:g} fps ({frames / opts.fps:.1f} s, "
          f"speed {opts.speed:g}x)")
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("animate", help="animate a run (CSV or bag): cart, rope, payload, x_ref and u",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, metavar="BAG_OR_CSV", help="a simulator CSV or a rosbag2 bag")
    p.add_argument("--out", type=Path, required=True, help="FILE.gif, or FILE.mp4 where ffmpeg is installed")
    p.add_argument("--fps", type=int, default=25, help="frames per second, 1-100 (default 25)")
    p.add_argument("--speed", type=float, default=1.0, help="run seconds per video second (default 1)")
    p.add_argument("--duration", type=float, help="show only the first DURATION seconds of the run")
    p.add_argument("--sim-params", type=Path, help="simulator parameter file for the rope length "
                                                    "(default: the shipped crane_sim.yaml)")
    p.add_argument("--rope-length", type=float, help="rope length [m], instead of the parameter file's")
    p.add_argument("--dpi", type=int, default=80, help="resolution (default 80: 640x480 pixels)")
    p.add_argument("--whole", action="store_true", help="bags: the whole recording, not only its last move")
    p.add_argument("--namespace", help="bags with several cranes: the one to animate, e.g. /crane1")
    p.set_defaults(func=run)
