"""`ftsm-crane results --quick`: the report command runs end to end and everything it cites exists."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ftsm_crane_control.core.config import controller_config_from_params, load_ros_params
from ftsm_crane_sim.tools.cli import main


@pytest.mark.timeout(120)
def test_quick_report_writes_every_figure_and_parameter_file_it_cites(tmp_path: Path) -> None:
    out = tmp_path / "results"
    assert main(["results", "--out", str(out), "--quick", "--quiet"]) == 0
    text = (out / "README.md").read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    links = re.findall(r"\[`([^`]+\.yaml)`\]", text)
    assert len(images) >= 8 and len(links) == 6
    for name in images:
        assert (out / name).stat().st_size > 10_000, name
    for name in links:
        cfg = controller_config_from_params(load_ros_params(out / name))
        assert cfg.gains.eta == 0.5
    for section in ("## 1.", "## 2.", "## 3.", "## Settings and runtime"):
        assert section in text
    assert "--quick" in text  # a smoke report says so
