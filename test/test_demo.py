"""`ftsm-crane demo` end to end: three ROS processes, a bag, the paper's bounds, nothing left running."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose

from ftsm_crane_control.core.paper import PAPER
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_sim.core.config import SIM_SCHEMA
from ftsm_crane_sim.core.simulator import Scenario, simulate
from ftsm_crane_sim.tools.bag_reader import read_trace

pytestmark = [pytest.mark.ros]

FTSM_CRANE = Path(sys.executable).parent / "ftsm-crane"
NODES = ("crane_sim", "ftsm_controller", "crane_recorder")

def _shipped_control_period() -> float:
    return float(SIM_SCHEMA.read_file(config_path("ftsm_crane_sim", "crane_sim.yaml"))["control_period"])


def _leftovers(domain: str) -> list[str]:
    """Crane node processes still running on this test's DDS domain."""
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            environ = (proc / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"ROS_DOMAIN_ID={domain}".encode() in environ and any(n in cmdline for n in NODES):
            found.append(f"{proc.name}: {cmdline}")
    return found


@pytest.mark.timeout(120)
def test_demo_lockstep_records_and_meets_the_papers_bounds(ros_env: dict[str, str], tmp_path: Path) -> None:
    env = ros_env
    out = tmp_path / "demo"
    duration = 5.0
    proc = subprocess.run([str(FTSM_CRANE), "demo", "--mode", "lockstep", "--duration", str(duration),
                           "--out", str(out)], env=env, capture_output=True, text=True, timeout=110)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert _leftovers(env["ROS_DOMAIN_ID"]) == []

    meta = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert (meta["version"], meta["storage_identifier"]) == (9, "mcap")
    metrics = json.loads((out / "metrics.json").read_text())
    m, loop = metrics["bag"], metrics["loop"]
    for name in ("settling_time", "peak_speed", "peak_swing", "peak_voltage"):
        assert PAPER[f"step.{name}"].agrees(m[name]), (name, m)
    assert "about 3.5 s" in proc.stdout
    # Lockstep answers every sample before the next one, and the bag holds every sample published.
    period = _shipped_control_period()
    assert loop["mode"] == "lockstep" and loop["control_period_s"] == pytest.approx(period)
    assert loop["samples_in_bag"] == loop["samples_published"] == round(duration / period) + 1
    assert loop["answered_on_time_pct"] == 100.0
    assert set(loop["cpu_share"]) == set(NODES)
    assert "samples answered before the next one: 100.00 %" in proc.stdout
    assert (out / "demo.png").read_bytes()[:4] == b"\x89PNG"
    for name in NODES:
        assert (out / f"{name}.log").exists()

    # Lockstep over ROS is the in-process simulation, sample for sample.
    trace = read_trace(out / "bag")
    ref = simulate(Scenario(duration=duration, dt=period, substeps=round(period / 0.001)))
    assert len(trace) == len(ref.t)
    assert_allclose(trace.t, ref.t, atol=1e-9)
    assert np.max(np.abs(trace.x - ref.x)) < 1e-6
    assert np.max(np.abs(trace.theta - ref.theta)) < 1e-6
    assert_allclose(trace.u, ref.u, atol=1e-6)


@pytest.mark.timeout(60)
def test_demo_fails_with_the_nodes_reason_and_stops_everything(ros_env: dict[str, str], tmp_path: Path) -> None:
    env = ros_env
    # 5 m is beyond the controller's soft track limits (2.1 m): it refuses to start.
    proc = subprocess.run([str(FTSM_CRANE), "demo", "--mode", "lockstep", "--target", "5", "--out",
                           str(tmp_path / "demo")], env=env, capture_output=True, text=True, timeout=55)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "ftsm_controller stopped while waiting for the controller and the recorder to connect" in proc.stderr
    assert "initial_target=5.0 m is outside the soft track limits" in proc.stderr  # the node's own output
    assert _leftovers(env["ROS_DOMAIN_ID"]) == []


def test_demo_rejects_bad_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ftsm_crane_sim.tools.cli import main

    assert main(["demo", "--duration", "0", "--out", str(tmp_path / "d")]) == 2
    assert "--duration must be in [0.5, 600], got 0.0" in capsys.readouterr().err
    (tmp_path / "d" / "bag").mkdir(parents=True)
    assert main(["demo", "--out", str(tmp_path / "d")]) == 2
    assert "exists already; choose another --out" in capsys.readouterr().err


@pytest.mark.timeout(90)
def test_demo_interrupted_stops_everything_and_closes_the_bag(ros_env: dict[str, str], tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.Popen([str(FTSM_CRANE), "demo", "--mode", "lockstep", "--duration", "60", "--out", str(out)],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 60.0
        sim_log = out / "crane_sim.log"
        while not (sim_log.exists() and "sim clock starts" in sim_log.read_text(errors="replace")):
            assert proc.poll() is None and time.monotonic() < end, proc.communicate()
            time.sleep(0.1)
        time.sleep(1.0)  # mid-run
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted; every process stopped" in err
    assert _leftovers(ros_env["ROS_DOMAIN_ID"]) == []
    meta = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts["/joint_states"] > 0  # the bag was closed with what had been recorded
