"""`colcon build` of the three packages gives the layout `ros2 run` / `ros2 launch` need, and the nodes run from it.

One build (colcon from PyPI, default isolated install, copies not symlinks) into a temporary
directory; the nodes are then started with the environment `install/setup.bash` sets, nothing else.
Here the launch files are parsed, and every executable and parameter file they name must exist in
the installed layout; test_ros_cli.py runs them with the upstream `ros2 launch`.
"""

from __future__ import annotations

import ast
import configparser
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from ftsm_crane_control.core.config import load_ros_params

pytestmark = [pytest.mark.ros]

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("ftsm_crane_control", "ftsm_crane_sim", "ftsm_crane_bridge")
VENV_BIN = Path(sys.executable).parent
LAUNCH_FILES = {"ftsm_crane_sim": ["sim_controller.launch.py"], "ftsm_crane_bridge": ["bridge_controller.launch.py"]}


def console_scripts(package: str) -> list[str]:
    """The console_scripts entry points declared in the package's setup.py."""
    tree = ast.parse((REPO / package / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            entry_points = ast.literal_eval(node.value)
            return [line.split("=")[0].strip() for line in entry_points["console_scripts"]]
    raise AssertionError(f"{package}/setup.py declares no console_scripts")


@pytest.fixture
def install(colcon_install: Path) -> Path:
    return colcon_install  # one build per session (conftest), shared with test_ros_cli.py


@pytest.mark.timeout(300)
def test_layout_for_ros2_run_and_launch(install: Path) -> None:
    for pkg in PACKAGES:
        prefix = install / pkg
        share = prefix / "share" / pkg
        assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()
        assert (share / "package.xml").read_text() == (REPO / pkg / "package.xml").read_text()
        shipped = sorted(p.name for p in (REPO / pkg / "config").glob("*.yaml"))
        assert shipped and sorted(p.name for p in (share / "config").glob("*.yaml")) == shipped
        for name in shipped:
            yaml.safe_load((share / "config" / name).read_text())
        for exe in console_scripts(pkg):
            path = prefix / "lib" / pkg / exe
            assert path.is_file() and os.access(path, os.X_OK), f"{path} missing: ros2 run {pkg} {exe} fails"
        cfg = configparser.ConfigParser()
        cfg.read(REPO / pkg / "setup.cfg")
        assert cfg["install"]["install_scripts"] == f"$base/lib/{pkg}"
        for name in LAUNCH_FILES.get(pkg, []):
            launch = share / "launch" / name
            assert launch.is_file() and not launch.is_symlink()
            assert launch.read_text() == (REPO / pkg / "launch" / name).read_text()
    # robot_state_publisher's URDF and the PlotJuggler layout, where README says they are
    share = install / "ftsm_crane_sim" / "share" / "ftsm_crane_sim"
    for shipped in ("urdf/crane.urdf", "plotjuggler/crane.xml"):
        assert (share / shipped).read_text() == (REPO / "ftsm_crane_sim" / shipped).read_text(), shipped


def _literal(tree: ast.Module, name: str) -> object:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f"no module-level {name}")


@pytest.mark.timeout(300)
@pytest.mark.parametrize(("package", "name"), [(p, n) for p, names in LAUNCH_FILES.items() for n in names])
def test_launch_files_name_what_is_installed(install: Path, package: str, name: str) -> None:
    tree = ast.parse((install / package / "share" / package / "launch" / name).read_text())
    compile(tree, name, "exec")
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in functions
    node_calls = ("Node", "LifecycleNode")  # serial_bridge is a managed node
    nodes = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") in node_calls]
    assert nodes
    launched = set()
    for call in nodes:
        kw = {k.arg: k.value for k in call.keywords}
        pkg, exe = ast.literal_eval(kw["package"]), ast.literal_eval(kw["executable"])
        assert (install / pkg / "lib" / pkg / exe).is_file(), f"{name} runs {pkg}/{exe}, which is not installed"
        assert "namespace" in kw and "parameters" in kw
        launched.add(exe)
    assert {"ftsm_controller", "crane_recorder"} <= launched
    assert ("crane_sim" if package == "ftsm_crane_sim" else "serial_bridge") in launched
    files = [_literal(tree, "CONTROLLER_FILES")]
    files.append({"sim": _literal(tree, "SIM_FILE")} if package == "ftsm_crane_sim"
                 else {"bridge": _literal(tree, "BRIDGE_FILE")})
    for table in files:
        assert isinstance(table, dict)
        for pkg, filename in table.values():
            assert (install / pkg / "share" / pkg / "config" / filename).is_file(), f"{name}: {pkg}/{filename}"
    # every launch argument the nodes read is declared
    declared = {entry[0] for entry in _literal(tree, "ARGUMENTS")}  # type: ignore[attr-defined]
    used = {n.slice.value for n in ast.walk(tree) if isinstance(n, ast.Subscript)
            and isinstance(n.value, ast.Name) and n.value.id == "arg" and isinstance(n.slice, ast.Constant)}
    assert used and used <= declared, f"{name} reads undeclared launch arguments {used - declared}"


@pytest.mark.timeout(300)
def test_nodes_run_from_the_installed_layout(install: Path, installed_env: dict[str, str], probe: Any,
                                             tmp_path: Path) -> None:
    env = installed_env
    graph = probe.node

    def lib(pkg: str, exe: str) -> str:
        return str(install / pkg / "lib" / pkg / exe)

    def share(pkg: str, name: str) -> str:
        return str(install / pkg / "share" / pkg / "config" / name)

    # The installed packages are the ones imported, and they find their installed parameter files.
    where = subprocess.run([sys.executable, "-c", "import ftsm_crane_bridge, ftsm_crane_control.tools.bag_writer as b; "
                            "from ftsm_crane_control.core.resources import config_path as c; "
                            "print(b.__file__); print(c('ftsm_crane_control', 'ftsm.yaml'))"],
                           env=env, capture_output=True, text=True, timeout=60)
    assert where.returncode == 0, where.stderr
    module, config = where.stdout.split()
    assert module.startswith(str(install)) and config == share("ftsm_crane_control", "ftsm.yaml")
    cli = subprocess.run([lib("ftsm_crane_sim", "ftsm-crane"), "--help"], env=env, capture_output=True, text=True,
                         timeout=60)
    assert cli.returncode == 0 and "analyze" in cli.stdout and "demo" in cli.stdout, cli.stderr

    diag: set[str] = set()
    graph.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diag.update(s.name for s in m.status), 100)
    samples = probe.collect(JointState, "/joint_states")
    commands: list[float] = []
    graph.create_subscription(Float64, "/voltage_cmd", lambda m: commands.append(m.data), 100)
    bag = tmp_path / "bag"
    argv = {
        "ftsm_controller": [lib("ftsm_crane_control", "ftsm_controller"), "--ros-args", "--params-file",
                            share("ftsm_crane_control", "ftsm.yaml"), "-r", "joint_states:=/probe/joint_states"],
        "crane_sim": [lib("ftsm_crane_sim", "crane_sim"), "--ros-args", "--params-file",
                      share("ftsm_crane_sim", "crane_sim.yaml"), "-p", "wait_for_subscribers:=2",  # this + recorder
                      "-p", "duration:=1.0"],
        "crane_recorder": [lib("ftsm_crane_control", "crane_recorder"), "--ros-args", "-p", f"bag:={bag}"],
        "serial_bridge": [lib("ftsm_crane_bridge", "serial_bridge"), "--ros-args", "--params-file",
                          share("ftsm_crane_bridge", "serial_bridge.yaml"), "-p", "port:=/dev/nonexistent_crane",
                          "-r", "joint_states:=/bridge/joint_states", "-r", "voltage_cmd:=/bridge/voltage_cmd"],
    }
    logs = {name: open(tmp_path / f"{name}.log", "wb") for name in argv}
    procs = {name: subprocess.Popen(cmd, env=env, stdout=logs[name], stderr=subprocess.STDOUT)
             for name, cmd in argv.items()}

    def output(name: str) -> str:
        return (tmp_path / f"{name}.log").read_text(errors="replace")

    try:
        probe_states = graph.create_publisher(JointState, "/probe/joint_states", 10)
        end = time.monotonic() + 30.0
        want = {"/ftsm_controller", "/serial_bridge"}
        period = float(load_ros_params(share("ftsm_crane_sim", "crane_sim.yaml"), "crane_sim")["control_period"])
        while not (want <= diag and commands and len(samples) >= round(1.0 / period) + 1):  # all of its second
            for name, p in procs.items():
                if name != "crane_sim":
                    assert p.poll() is None, f"{name} exited {p.returncode}:\n{output(name)}"
            assert time.monotonic() < end, (f"only {sorted(diag)} came up; commands {commands[:3]}, "
                                            f"{len(samples)} samples\n{output('crane_sim')}")
            if probe_states.get_subscription_count():
                state = JointState(name=["cart", "swing"], position=[0.0, 0.0], velocity=[0.0, 0.0])
                state.header.stamp = graph.get_clock().now().to_msg()
                probe_states.publish(state)
            probe.spin_for(0.05)
        assert commands[-1] == 0.0  # the shipped file starts the controller disabled
        assert procs["crane_sim"].wait(30.0) == 0, output("crane_sim")  # stopped by itself after `duration`
        for name in ("ftsm_controller", "serial_bridge", "crane_recorder"):
            procs[name].send_signal(signal.SIGINT)
        for name in ("ftsm_controller", "serial_bridge", "crane_recorder"):
            assert procs[name].wait(15.0) == 0, f"{name} did not exit cleanly on SIGINT:\n{output(name)}"
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in logs.values():
            f.close()
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts.get("/joint_states", 0) == len(samples) and counts.get("/diagnostics", 0) > 0, counts
