"""The packages through the upstream ROS 2 command line, as a user meets them after `colcon build`.

`ros2 launch` of every installed launch file with its defaults and with the README's examples,
in namespaces, stopped as a terminal stops it (SIGINT to the whole process group; launch then
signals its children again); `ros2 param get/set`, `ros2 topic hz`, `ros2 service call` on the
running crane; `ros2 run` of every executable; `ros2 interface show` in the venv. Each command runs
in its own session (setsid), so the SIGINT reaches exactly its processes. The `ros2` CLI comes from
.venv (./dev.sh setup installs it from ../shared/ros2-cli/) or a full ROS 2 install; without one
these tests skip and say why.
"""

from __future__ import annotations

import itertools
import os
import re
import signal
import subprocess
import time
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest
import yaml

pytestmark = [pytest.mark.ros, pytest.mark.ros_cli]

PROBLEMS = ("Traceback", "process has died", "RCLError", "KeyboardInterrupt", "Unknown child process")
_names = itertools.count()


class Session:
    """One command in a new session, output to a log file; `interrupt` = Ctrl-C in its terminal."""

    def __init__(self, argv: list[str], env: Mapping[str, str], log_dir: Path, cwd: Path) -> None:
        self.argv = argv
        self.log = log_dir / f"{Path(argv[1]).name}-{next(_names)}.log"
        self._fh = open(self.log, "wb")
        self.proc = subprocess.Popen(argv, env=dict(env), cwd=cwd, stdout=self._fh, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    @property
    def output(self) -> str:
        self._fh.flush()
        return self.log.read_text(errors="replace")

    def describe(self) -> str:
        return f"{' '.join(self.argv)}\n-> {self.proc.poll()}\n{self.output[-4000:]}"

    def wait_for(self, pattern: str, timeout: float) -> None:
        end = time.monotonic() + timeout
        while re.search(pattern, self.output) is None:
            if self.proc.poll() is not None:
                raise AssertionError(f"ended before {pattern!r}:\n{self.describe()}")
            if time.monotonic() > end:
                raise AssertionError(f"no {pattern!r} after {timeout} s:\n{self.describe()}")
            time.sleep(0.1)

    def interrupt(self, timeout: float = 30.0) -> int:
        """SIGINT to the process group, as the terminal sends it; the exit code."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
        return self.wait(timeout)

    def wait(self, timeout: float) -> int:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"still running after {timeout} s:\n{self.describe()}") from None

    def kill(self) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait()

    def assert_clean(self, rc: int) -> None:
        out = self.output
        assert rc == 0, self.describe()
        found = [p for p in PROBLEMS if p in out]
        assert not found, f"{found} in the output of {' '.join(self.argv)}:\n{out[-4000:]}"


class Cli:
    """Runs `ros2 ...` in the colcon-installed environment of one test."""

    def __init__(self, ros2: str, env: Mapping[str, str], tmp: Path) -> None:
        self.ros2 = ros2
        self.env = env
        self.tmp = tmp
        self.sessions: list[Session] = []

    def start(self, *args: str) -> Session:
        s = Session([self.ros2, *args], self.env, self.tmp, self.tmp)
        self.sessions.append(s)
        return s

    def run(self, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run([self.ros2, *args], env=dict(self.env), cwd=self.tmp, capture_output=True, text=True,
                              timeout=timeout, stdin=subprocess.DEVNULL)

    def until(self, args: tuple[str, ...], pattern: str, timeout: float = 60.0) -> str:
        """Repeat a query until its output matches (discovery takes a moment); that output."""
        end = time.monotonic() + timeout
        while True:
            r = self.run(*args)
            if re.search(pattern, r.stdout + r.stderr):
                return r.stdout + r.stderr
            if time.monotonic() > end:
                raise AssertionError(f"ros2 {' '.join(args)}: no {pattern!r} after {timeout} s:\n{r.stdout}{r.stderr}"
                                     + "".join(f"\n--- {s.describe()}" for s in self.sessions))
            time.sleep(0.5)


@pytest.fixture
def cli(ros2_cli: str, installed_env: dict[str, str], tmp_path: Path) -> Iterator[Cli]:
    c = Cli(ros2_cli, installed_env, tmp_path)
    yield c
    for s in c.sessions:
        s.kill()


def _share_of(cli: Cli, package: str, name: str) -> Path:
    """A shipped parameter file in the colcon install the test runs."""
    prefix = next(p for p in cli.env["AMENT_PREFIX_PATH"].split(os.pathsep) if p.endswith(f"/{package}"))
    return Path(prefix) / "share" / package / "config" / name


def _share(install: Path, package: str, *parts: str) -> Path:
    return install / package / "share" / package / Path(*parts)


# (what, launch command line, what the log shows once the crane is up)
SIM_UP = r"\[crane_sim\]: subscribers matched: sim clock starts|\[\w+\.crane_sim\]: subscribers matched"


@pytest.mark.timeout(240)
def test_sim_launch_with_its_defaults(cli: Cli) -> None:
    """Defaults; then `ros2 topic hz` and `ros2 service call` on the running crane."""
    launch = cli.start("launch", "ftsm_crane_sim", "sim_controller.launch.py")
    launch.wait_for(SIM_UP, 90.0)
    hz = cli.start("topic", "hz", "/joint_states")
    hz.wait_for(r"average rate: \d+", 60.0)
    hz.interrupt()
    out = cli.until(("service", "call", "/ftsm_controller/enable", "std_srvs/srv/SetBool", "{data: true}"),
                    r"success=True")
    assert "message='enabled'" in out
    launch.wait_for(r"controller enabled", 10.0)
    launch.assert_clean(launch.interrupt())
    assert "ftsm law" in launch.output


@pytest.mark.timeout(240)
def test_sim_launch_readme_example_in_a_namespace(cli: Cli) -> None:
    """The README's example: SMC in /crane1, lockstep 10 s, recorded; it ends by itself."""
    launch = cli.start("launch", "ftsm_crane_sim", "sim_controller.launch.py", "controller:=smc", "namespace:=crane1",
                       "enabled:=true", "initial_target:=1.5", "mode:=lockstep", "duration:=10", "record:=true",
                       "bag:=out/run1")
    launch.wait_for(r"\[crane1\.ftsm_controller\]: smc law", 90.0)
    launch.assert_clean(launch.wait(180.0))
    out = launch.output
    assert "move (step) from 0.0000 m to 1.5 m" in out and "duration 10.0 s reached" in out, out[-3000:]
    meta = yaml.safe_load((cli.tmp / "out" / "run1" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    sim = yaml.safe_load(Path(_share_of(cli, "ftsm_crane_sim", "crane_sim.yaml")).read_text())["/**"]["ros__parameters"]
    period = sim.get("control_period") or sim["dt"]
    assert counts["/crane1/joint_states"] == round(10.0 / period) + 1, counts  # samples 0..N: the recorder saw 0


@pytest.mark.timeout(240)
def test_param_get_shows_the_law_asked_for_and_a_law_switch_needs_its_gains(cli: Cli) -> None:
    launch = cli.start("launch", "ftsm_crane_sim", "sim_controller.launch.py", "controller:=tsm", "namespace:=crane2")
    launch.wait_for(SIM_UP, 90.0)
    cli.until(("param", "get", "--no-daemon", "/crane2/ftsm_controller", "law"), r"String value is: tsm")
    cli.until(("param", "get", "--no-daemon", "/crane2/ftsm_controller", "k1"), r"Double value is: 9\.5")
    out = cli.until(("param", "set", "--no-daemon", "/crane2/ftsm_controller", "law", "smc"), r"Setting parameter")
    assert "Setting parameter failed: law tsm -> smc refused" in out, out
    cli.until(("param", "get", "--no-daemon", "/crane2/ftsm_controller", "law"), r"String value is: tsm")
    launch.assert_clean(launch.interrupt())


@pytest.mark.timeout(240)
def test_bridge_launch_defaults_and_readme_example(cli: Cli, colcon_install: Path) -> None:
    """Defaults (no crane on /dev/ttyACM0: the managed bridge's configure fails and it stays
    unconfigured) and the README example on the virtual MCU, with a calibration file keyed by the
    node's name, in a namespace, recorded."""
    launch = cli.start("launch", "ftsm_crane_bridge", "bridge_controller.launch.py")
    launch.wait_for(r"\[ftsm_controller\]: ftsm law", 90.0)
    launch.wait_for(r"\[serial_bridge\]: configure failed", 60.0)
    launch.assert_clean(launch.interrupt())

    link = cli.tmp / "crane_mcu"
    mcu = cli.start("run", "ftsm_crane_sim", "virtual_mcu", "--link", str(link))
    mcu.wait_for(r"virtual_mcu: serial port", 60.0)
    doc = yaml.safe_load(_share(colcon_install, "ftsm_crane_bridge", "config", "serial_bridge.yaml").read_text())
    params = doc["/**"]["ros__parameters"]
    params["cart_offset"] = 201.0  # non-default: the file must reach the namespaced bridge
    (cli.tmp / "calib.yaml").write_text(yaml.safe_dump({"serial_bridge": {"ros__parameters": params}}))
    launch = cli.start("launch", "ftsm_crane_bridge", "bridge_controller.launch.py", f"port:={link}",
                       "bridge_params:=calib.yaml", "record:=true", "bag:=out/crane_run1", "namespace:=crane3")
    launch.wait_for(r"\[crane3\.serial_bridge\]: connected", 90.0)
    cli.until(("param", "get", "--no-daemon", "/crane3/serial_bridge", "cart_offset"), r"Double value is: 201\.0")
    launch.wait_for(r"\[crane3\.crane_recorder\]: recording", 60.0)
    launch.assert_clean(launch.interrupt())
    mcu.assert_clean(mcu.interrupt())
    assert (cli.tmp / "out" / "crane_run1" / "metadata.yaml").is_file()


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("args", "message"), [
    (("controller_params:=/nonexistent/smc.yaml",),
     "controller_params: no such parameter file '/nonexistent/smc.yaml'"),
    (("sim_params:=typo.yaml",), "has no section for node /crane5/crane_sim (its keys: crane_simm)"),
    (("initial_target:=one",), "launch argument initial_target must be a number"),
])
def test_a_bad_launch_argument_fails_loudly(cli: Cli, args: tuple[str, ...], message: str) -> None:
    (cli.tmp / "typo.yaml").write_text("crane_simm:\n  ros__parameters:\n    dt: 0.001\n")
    launch = cli.start("launch", "ftsm_crane_sim", "sim_controller.launch.py", "namespace:=crane5", *args)
    rc = launch.wait(90.0)
    assert rc != 0 and message in launch.output, launch.describe()
    assert "process started" not in launch.output


def _console_scripts(package: str) -> list[str]:
    import ast

    tree = ast.parse((Path(__file__).resolve().parents[1] / package / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            return [line.split("=")[0].strip() for line in ast.literal_eval(node.value)["console_scripts"]]
    raise AssertionError(f"{package}/setup.py declares no console_scripts")


@pytest.mark.timeout(240)
def test_ros2_run_of_every_executable_starts_and_stops_cleanly(cli: Cli, colcon_install: Path) -> None:
    smc = _share(colcon_install, "ftsm_crane_control", "config", "smc.yaml")
    link = cli.tmp / "mcu"
    # how each executable is started, and the log line that says it is up
    how: dict[str, tuple[tuple[str, ...], str]] = {
        "ftsm_controller": (("--ros-args", "-r", "__ns:=/crane2", "--params-file", str(smc)),
                            r"\[crane2\.ftsm_controller\]: smc law"),
        "crane_sim": (("--ros-args", "-r", "__ns:=/crane2"), r"starts when 1 joint_states subscriber"),
        "crane_recorder": (("--ros-args", "-r", "__ns:=/crane2", "-p", "bag:=bag"), r"recording /crane2/joint_states"),
        "virtual_mcu": (("--link", str(link)), r"virtual_mcu: serial port"),
        "serial_bridge": (("--ros-args", "-p", f"port:={link}", "-p", "autostart:=true", "-r", "__ns:=/crane9"),
                          r"\[crane9\.serial_bridge\]: connected"),
    }
    run: dict[str, Session] = {}
    for package in ("ftsm_crane_control", "ftsm_crane_sim", "ftsm_crane_bridge"):
        for exe in _console_scripts(package):
            if exe == "ftsm-crane":  # the command-line tool, not a node
                r = cli.run("run", package, exe, "--help")
                assert r.returncode == 0 and "simulate" in r.stdout, r.stderr
                continue
            assert exe in how, f"add {exe} to this test"
            run[exe] = cli.start("run", package, exe, *how[exe][0])
            if exe == "virtual_mcu":
                run[exe].wait_for(how[exe][1], 60.0)  # the bridge needs its pty
    for exe, s in run.items():
        s.wait_for(how[exe][1], 90.0)
    mcu = run.pop("virtual_mcu")
    for sess in run.values():
        sess.assert_clean(sess.interrupt())
    mcu.assert_clean(mcu.interrupt())


@pytest.mark.timeout(120)
def test_ros2_interface_show_finds_the_venvs_messages(cli: Cli) -> None:
    r = cli.run("interface", "show", "std_msgs/msg/Float64")
    assert r.returncode == 0 and "float64 data" in r.stdout, r.stdout + r.stderr

