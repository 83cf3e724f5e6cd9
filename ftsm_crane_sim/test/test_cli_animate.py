"""`ftsm-crane animate`: a GIF of the run from a CSV or a bag, its frame count, and refusals."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from ftsm_crane_control.core.interface import CONTROLLER_STATE_LABEL
from ftsm_crane_control.tools.bag_writer import BagWriter, typestore
from ftsm_crane_sim.core.simulator import Scenario, SimResult, simulate
from ftsm_crane_sim.tools.cli import main

ORANGE = np.array([255, 127, 14])  # matplotlib tab:orange, the payload
BLUE = np.array([31, 119, 180])  # tab:blue, the cart


@pytest.fixture(scope="module")
def step(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SimResult]:
    res = simulate(Scenario(duration=5.0))
    path = tmp_path_factory.mktemp("run") / "step.csv"
    assert main(["simulate", "--duration", "5", "--csv", str(path)]) == 0
    return path, res


def _frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as im:
        out = []
        for k in range(im.n_frames):
            im.seek(k)
            out.append(np.asarray(im.convert("RGB"), dtype=int))
        return out


def _centroid_column(frame: np.ndarray, color: np.ndarray) -> float:
    hits = np.nonzero(np.abs(frame - color).sum(axis=2) < 40)
    assert len(hits[1]) > 20, "colour not found in the frame"
    return float(hits[1].mean())


@pytest.mark.parametrize(("fps", "speed", "duration", "frames"), [
    (2, 1.0, None, 11),  # 5 s at 2 fps: t = 0, 0.5, ..., 5
    (4, 2.0, None, 11),  # twice as fast: the same frames
    (5, 1.0, 1.0, 6),
    (3, 0.5, 1.0, 7),  # slow motion
])
def test_frame_count_follows_fps_speed_and_duration(tmp_path: Path, step: tuple[Path, SimResult], fps: int,
                                                    speed: float, duration: float | None, frames: int) -> None:
    out = tmp_path / "a.gif"
    args = ["animate", str(step[0]), "--out", str(out), "--fps", str(fps), "--speed", str(speed), "--dpi", "40"]
    assert main(args + ([] if duration is None else ["--duration", str(duration)])) == 0
    with Image.open(out) as im:
        assert im.n_frames == frames
        assert im.size == (320, 240)  # 8 x 6 in at --dpi 40
        assert im.info["duration"] == pytest.approx(1000 / fps, abs=10)  # [ms] per frame; GIF keeps 1/100 s


def test_the_picture_moves_as_the_crane_does(tmp_path: Path, step: tuple[Path, SimResult]) -> None:
    out = tmp_path / "a.gif"
    assert main(["animate", str(step[0]), "--out", str(out), "--fps", "2", "--dpi", "50"]) == 0
    frames = _frames(out)
    cart = [_centroid_column(f, BLUE) for f in frames]
    payload = [_centroid_column(f, ORANGE) for f in frames]
    # The cart travels 1.5 m of the 2.1 m axis (400 px wide at dpi 50 minus margins): well over 100 px.
    assert cart[-1] - cart[0] > 100 and payload[-1] - payload[0] > 100
    assert all(b >= a - 1 for a, b in zip(cart, cart[1:], strict=False))  # a step: never backwards
    assert abs(payload[-1] - cart[-1]) < 3  # at rest the payload hangs under the cart


def _write_bag(path: Path, res: SimResult) -> None:
    ts = typestore()
    T = ts.types
    with BagWriter(path) as bag:
        for topic, kind in (("/joint_states", "sensor_msgs/msg/JointState"),
                            ("/controller_state", "std_msgs/msg/Float64MultiArray")):
            bag.add_topic(topic, kind)
        dims = [T["std_msgs/msg/MultiArrayDimension"](label=CONTROLLER_STATE_LABEL, size=8, stride=8)]
        for k in range(len(res.t)):
            t = float(res.t[k])
            sec = math.floor(t)
            header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
                sec=sec, nanosec=round((t - sec) * 1e9)), frame_id="")
            js = T["sensor_msgs/msg/JointState"](header=header, name=["cart", "swing"],
                                                 position=np.array([res.x[k], res.theta[k]]),
                                                 velocity=np.array([res.x_dot[k], res.theta_dot[k]]),
                                                 effort=np.array([], dtype=float))
            st = T["std_msgs/msg/Float64MultiArray"](
                layout=T["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0),
                data=np.array([t, res.x_ref[k], 0.0, res.s1[k], res.s2[k], res.S[k], res.u[k], 0.0]))
            log = 10**18 + k * 1_000_000
            bag.write("/joint_states", log, bytes(ts.serialize_cdr(js, "sensor_msgs/msg/JointState")))
            bag.write("/controller_state", log + 1000, bytes(ts.serialize_cdr(st, "std_msgs/msg/Float64MultiArray")))


def test_a_bag_animates_like_its_csv(tmp_path: Path, step: tuple[Path, SimResult],
                                     capsys: pytest.CaptureFixture[str]) -> None:
    _write_bag(tmp_path / "bag", step[1])
    common = ["--fps", "2", "--duration", "2", "--dpi", "40"]
    assert main(["animate", str(tmp_path / "bag"), "--out", str(tmp_path / "bag.gif"), *common]) == 0
    assert f"wrote {tmp_path / 'bag.gif'}: 5 frames at 2 fps" in capsys.readouterr().out
    assert main(["animate", str(step[0]), "--out", str(tmp_path / "csv.gif"), *common]) == 0
    bag_frames, csv_frames = _frames(tmp_path / "bag.gif"), _frames(tmp_path / "csv.gif")
    assert len(bag_frames) == len(csv_frames) == 5
    for a, b in zip(bag_frames, csv_frames, strict=True):
        assert abs(_centroid_column(a, ORANGE) - _centroid_column(b, ORANGE)) < 1.5


@pytest.mark.parametrize(("args", "reason"), [
    (["--out", "{tmp}/a.png"], "--out must end in .gif or .mp4"),
    (["--out", "{tmp}/no/such/dir/a.gif"], "directory {tmp}/no/such/dir does not exist"),
    (["--out", "{tmp}/a.gif", "--fps", "0"], "--fps must be a whole number from 1 to 100"),
    (["--out", "{tmp}/a.gif", "--speed", "-1"], "--speed must be a positive number"),
    (["--out", "{tmp}/a.gif", "--duration", "0"], "--duration must be a positive number"),
    (["--out", "{tmp}/a.gif", "--rope-length", "nan"], "--rope-length must be a positive number"),
    (["--out", "{tmp}/a.gif", "--fps", "100", "--speed", "0.01"], "more than 20000; shorten --duration"),
])
def test_bad_options_are_refused_with_the_reason(tmp_path: Path, step: tuple[Path, SimResult], args: list[str],
                                                 reason: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["animate", str(step[0]), *[a.format(tmp=tmp_path) for a in args]]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("ftsm-crane animate: error: ") and reason.format(tmp=tmp_path) in err
    assert len(err.strip().splitlines()) == 1
    assert not list(tmp_path.glob("a.*"))


def test_bad_runs_are_refused_with_the_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / "a.gif")
    assert main(["animate", str(tmp_path / "missing.csv"), "--out", out]) == 2
    assert "does not exist" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("time,position\n0,0\n")
    assert main(["animate", str(bad), "--out", out]) == 2
    assert "is not a simulator CSV" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["animate", str(tmp_path / "empty"), "--out", out]) == 2
    assert "not a rosbag2 bag" in capsys.readouterr().err
    assert not (tmp_path / "a.gif").exists()


@pytest.mark.skipif(shutil.which("ffmpeg") is not None, reason="ffmpeg is installed: MP4 is written")
def test_mp4_without_ffmpeg_says_so(tmp_path: Path, step: tuple[Path, SimResult],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["animate", str(step[0]), "--out", str(tmp_path / "a.mp4")]) == 2
    assert "needs ffmpeg on PATH" in capsys.readouterr().err
