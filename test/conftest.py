"""Shared fixtures of the system tests: a private DDS domain per test, node processes, a probe node.

- `ros_env`: an environment for subprocesses (and this process) with its own ROS_DOMAIN_ID and
  LOCALHOST discovery, so repeated or parallel runs never see each other. Ids come from
  FTSM_TEST_DOMAINS ("lo-hi", default 1-101), spread by pytest-xdist worker, pid and a counter.
- `start_node`: starts `.venv/bin/<exe> --ros-args --params-file ... -p name:=value ...` in that
  domain, output to a log file; every node still running at the end of the test is stopped with
  SIGINT, then SIGKILL after a grace period. `NodeProcess.output` gives its log for assertion messages.
- `probe`: an rclpy node in this process on the same domain, with helpers to spin until a
  condition holds, collect messages and call services.
- `colcon_install`: one `colcon build` of the three packages per session (a temp dir), and
  `installed_env`: the environment after `source install/setup.bash`, with the venv in
  AMENT_PREFIX_PATH (its message packages) and on PATH, on this test's domain.
- `ros2_cli`: the upstream `ros2` command (installed into .venv by ./dev.sh setup, or on PATH from
  a full ROS 2 install); the test is skipped, with the reason, when there is none.
"""

from __future__ import annotations

import itertools
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

BIN = Path(sys.executable).parent
_counter = itertools.count()  # domain ids
_logs = itertools.count()  # log file names


def _domain_range() -> tuple[int, int]:
    text = os.environ.get("FTSM_TEST_DOMAINS", "1-101")
    try:
        lo, hi = (int(v) for v in text.split("-"))
    except ValueError:
        raise pytest.UsageError(f"FTSM_TEST_DOMAINS must look like 40-59, got {text!r}") from None
    # 232 is Fast DDS's highest domain; ids 102-214 put DDS ports inside Linux's ephemeral range, which
    # works unless an ephemeral port happens to be taken, so the default stays 1-101.
    if not 1 <= lo <= hi <= 232:
        raise pytest.UsageError(f"FTSM_TEST_DOMAINS must lie within 1-232, got {text!r}")
    return lo, hi


def next_domain_id() -> int:
    """A domain id for one test: distinct per xdist worker and per test, shuffled by pid."""
    lo, hi = _domain_range()
    span = hi - lo + 1
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0").lstrip("gw") or "0"
    return lo + (os.getpid() * 7 + int(worker) * 5 + next(_counter)) % span


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Environment of this test's nodes; also applied to this process for the probe node."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(next_domain_id()))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    return env


def ros_value(value: object) -> str:
    """A value as `-p name:=value` needs it (YAML): true/false, .nan, repr of floats."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return ".nan"
        if math.isinf(value):
            return ".inf" if value > 0 else "-.inf"
        return repr(value)
    return str(value)


class NodeProcess:
    """One node as a subprocess; output (stdout and stderr) goes to `log`."""

    def __init__(
        self,
        exe: str,
        *,
        env: Mapping[str, str],
        log_dir: Path,
        params_file: Path | str | None = None,
        params: Mapping[str, object] | None = None,
        namespace: str | None = None,
        ros_args: Sequence[str] = (),
    ) -> None:
        args = [str(BIN / exe), "--ros-args"]
        if params_file is not None:
            args += ["--params-file", str(params_file)]
        for name, value in (params or {}).items():
            args += ["-p", f"{name}:={ros_value(value)}"]
        if namespace:
            args += ["-r", f"__ns:={namespace}"]
        args += list(ros_args)
        self.exe = exe
        self.args = args
        self.log = log_dir / f"{exe}{namespace.replace('/', '_') if namespace else ''}-{next(_logs)}.log"
        self._fh = open(self.log, "wb")
        self.proc = subprocess.Popen(args, env=dict(env), stdout=self._fh, stderr=subprocess.STDOUT)

    @property
    def output(self) -> str:
        if not self._fh.closed:
            self._fh.flush()
        return self.log.read_text(errors="replace")

    def running(self) -> bool:
        return self.proc.poll() is None

    def wait(self, timeout: float) -> int:
        """Wait for a node that ends by itself; kill it (and fail) if it takes longer."""
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise AssertionError(f"{self.exe} still running after {timeout} s:\n{self.output[-3000:]}") from None

    def stop(self, timeout: float = 5.0) -> int:
        """SIGINT, then SIGKILL after `timeout`; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._fh.close()
        return self.proc.returncode

    def describe(self) -> str:
        return f"{' '.join(self.args)}\n-> {self.proc.poll()}\n{self.output[-3000:]}"


StartNode = Callable[..., NodeProcess]


@pytest.fixture
def start_node(ros_env: dict[str, str], tmp_path: Path) -> Iterator[StartNode]:
    """`start_node("crane_sim", params_file=..., params={...}, namespace="/crane1")` -> NodeProcess."""
    procs: list[NodeProcess] = []

    def start(exe: str, **kwargs: Any) -> NodeProcess:
        p = NodeProcess(exe, env=ros_env, log_dir=tmp_path, **kwargs)
        procs.append(p)
        return p

    yield start
    for p in reversed(procs):
        p.stop()


class Probe:
    """A test-side rclpy node with its own context and executor."""

    def __init__(self, node: Node, executor: SingleThreadedExecutor) -> None:
        self.node = node
        self.executor = executor
        self._subs: dict[str, Any] = {}

    def wait_exit(self, proc: NodeProcess, timeout: float) -> int:
        """Spin (so this node keeps answering) until `proc` ends by itself; its exit code."""
        self.spin_until(lambda: not proc.running(), timeout, f"{proc.exe} to end", proc.describe)
        return proc.wait(1.0)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(end - time.monotonic(), 0.0)))

    def spin_until(self, cond: Callable[[], bool], timeout: float, what: str,
                   context: Callable[[], str] = lambda: "") -> None:
        """Spin until cond() holds; AssertionError naming `what` (and `context()`) after timeout s."""
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{context()}")
            self.executor.spin_once(timeout_sec=0.05)

    def collect(self, msg_type: Any, topic: str, qos: QoSProfile | int | None = None) -> list[Any]:
        """A list that fills with every message received on `topic` (reliable, deep queue by default)."""
        box: list[Any] = []
        self._subs[topic] = self.node.create_subscription(
            msg_type, topic, box.append,
            qos if qos is not None else QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE))
        return box

    def matched(self, topic: str) -> int:
        """Publishers matched with the `collect` subscription of `topic`."""
        return int(self._subs[topic].get_publisher_count())

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 10.0) -> Any:
        client = self.node.create_client(srv_type, name)
        try:
            self.spin_until(client.service_is_ready, timeout, f"service {name}")
            future = client.call_async(request)
            self.spin_until(future.done, timeout, f"response of {name}")
            return future.result()
        finally:
            self.node.destroy_client(client)


@pytest.fixture
def probe(ros_env: dict[str, str]) -> Iterator[Probe]:
    context = Context()
    rclpy.init(context=context, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node(f"pytest_probe_{os.getpid()}", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield Probe(node, executor)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("ftsm_crane_control", "ftsm_crane_sim", "ftsm_crane_bridge")


@pytest.fixture(scope="session")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`colcon build` of the three packages (copies, isolated install) into a temp dir; its install/."""
    tmp = tmp_path_factory.mktemp("colcon")
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    proc = subprocess.run(
        [str(BIN / "colcon"), "--log-base", str(tmp / "log"), "build", "--base-paths", str(REPO),
         "--build-base", str(tmp / "build"), "--install-base", str(tmp / "install"),
         "--packages-select", *PACKAGES],
        cwd=tmp, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "3 packages finished" in proc.stdout, proc.stdout
    return tmp / "install"


@pytest.fixture
def installed_env(colcon_install: Path, ros_env: dict[str, str]) -> dict[str, str]:
    """The environment after `source install/setup.bash` (+ the venv), on this test's DDS domain."""
    base = dict(ros_env)
    base["PATH"] = f"{BIN}{os.pathsep}{base.get('PATH', '')}"
    venv = str(BIN.parent)
    base["AMENT_PREFIX_PATH"] = venv + (os.pathsep + base["AMENT_PREFIX_PATH"] if base.get("AMENT_PREFIX_PATH") else "")
    out = subprocess.run(["bash", "-c", f"source {colcon_install / 'setup.bash'} && env -0"], env=base,
                         capture_output=True, check=True, timeout=60).stdout
    return dict(item.split("=", 1) for item in out.decode().split("\0") if "=" in item)


@pytest.fixture(scope="session")
def ros2_cli() -> str:
    """Path of the upstream `ros2` command with `launch` (the venv's first, then PATH)."""
    found = shutil.which("ros2", path=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    if found is None:
        pytest.skip("no `ros2` command line: ./dev.sh setup installs it from ../shared/ros2-cli/install.sh "
                    "when that kit is beside the clone; or source a full ROS 2 Jazzy install")
    probe = subprocess.run([found, "launch", "--help"], capture_output=True, text=True, timeout=120)
    if probe.returncode != 0:
        pytest.skip(f"`{found} launch` is not available: {(probe.stderr or probe.stdout).strip()[-300:]}")
    return found
