"""The simulated crane's URDF, sized from a crane_sim parameter file (the plant) and a controller file.

    python -m ftsm_crane_sim.tools.urdf SIM_YAML [CONTROLLER_YAML] > crane.urdf

The URDF itself (links, joints, limits) is `ftsm_crane_control.tools.urdf`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ftsm_crane_control.core.config import load_ros_params
from ftsm_crane_control.core.interface import CART_JOINT, SWING_JOINT
from ftsm_crane_control.tools.urdf import CraneGeometry, crane_urdf, default_track
from ftsm_crane_sim.core.config import CRANE_PREFIX, plant_from_params

__all__ = ["urdf_from_files", "DEFAULT_URDF", "main"]

DEFAULT_URDF = "crane.urdf"  # shipped in share/ftsm_crane_sim/urdf/, from the shipped parameter files


def urdf_from_files(sim_params: str | Path, controller_params: str | Path | None = None) -> str:
    """The URDF of the crane in a crane_sim parameter file, with the track limits of a controller file.

    The rope, masses, amplifier range and joint names come from the simulator's file (the plant,
    which may differ from the controller's model); track_min/track_max from the controller's file,
    or the controller's defaults where it has none.
    """
    sim = load_ros_params(sim_params, "crane_sim")
    crane, plant = plant_from_params({k: v for k, v in sim.items() if k.startswith(CRANE_PREFIX) or
                                      k.startswith("plant.")})
    track = default_track()
    if controller_params is not None:
        ctrl = load_ros_params(controller_params, "ftsm_controller")
        track = (float(ctrl.get("track_min", track[0])), float(ctrl.get("track_max", track[1])))
    return crane_urdf(CraneGeometry(crane, *track, u_max=plant.u_sat,
                                    cart_joint=str(sim.get("cart_joint", CART_JOINT)),
                                    swing_joint=str(sim.get("swing_joint", SWING_JOINT))))



def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not 1 <= len(args) <= 2:
        print("usage: python -m ftsm_crane_sim.tools.urdf SIM_YAML [CONTROLLER_YAML] > crane.urdf", file=sys.stderr)
        return 2
    try:
        sys.stdout.write(urdf_from_files(*args))
    except ValueError as exc:
        print(f"ftsm_crane_sim.tools.urdf: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
