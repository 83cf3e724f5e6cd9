"""One of the paper's experiments as the lab ran it: virtual_mcu + serial_bridge + ftsm_controller
over ROS, recorded to a bag by crane_recorder (ftsm_crane_sim.tools.experiments.run_on_hardware_path)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.tools.experiments import lab_crane_file, run_on_hardware_path

pytestmark = [pytest.mark.ros, pytest.mark.timeout(180)]


def test_one_experiment_through_the_hardware_path_is_recorded_and_moves_the_crane(
        tmp_path: Path, ros_env: dict[str, str], monkeypatch: pytest.MonkeyPatch) -> None:
    for k, v in ros_env.items():
        monkeypatch.setenv(k, v)
    e = run_on_hardware_path(lab_crane_file(), "ftsm", ReferenceKind.STEP, tmp_path, duration=3.0)
    assert (tmp_path / "bag" / "metadata.yaml").exists()
    m = e.metrics()
    assert e.run.x_ref[-1] == pytest.approx(1.5)
    # the move starts near the origin: the controller held the cart where its first reading was
    # (holding under noise, friction and deadband, it may creep a few centimetres before the move)
    assert abs(e.run.x[0]) < 0.05
    assert 0.5 < float(np.max(e.run.x)) < 1.6 and m.peak_swing > 0.02  # the crane moved toward the target
    assert e.run.t[-1] > 2.5
