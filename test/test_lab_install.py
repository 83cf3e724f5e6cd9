"""The lab PC's install: the hardware path (ftsm_crane_control + ftsm_crane_bridge) runs without scipy or matplotlib.

Each process gets an import blocker first, `sys.modules['scipy'] = sys.modules['matplotlib'] = None`,
so any `import scipy...` or `import matplotlib...` in it raises ImportError, as on a machine where
they are not installed. The blocker is checked to work on a simulator module that needs scipy.
"""

from __future__ import annotations

import importlib.metadata
import pkgutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

import ftsm_crane_bridge
import ftsm_crane_control
from ftsm_crane_control.core.resources import config_path

BLOCKER = "import sys\nsys.modules['scipy'] = sys.modules['matplotlib'] = None  # as if not installed\n"
LAB_PACKAGES = (ftsm_crane_control, ftsm_crane_bridge)
TARGET = 1.5  # [m]
RUN = 5.0  # [s] of MCU time after the first command: the move settles in about 3.5 s


def _modules(pkg: Any) -> list[str]:
    return [pkg.__name__] + sorted(m.name for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."))


def _blocked(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", BLOCKER + code], capture_output=True, text=True, timeout=120)


def test_every_module_of_control_and_bridge_imports_without_scipy_or_matplotlib() -> None:
    modules = [m for pkg in LAB_PACKAGES for m in _modules(pkg)]
    assert {"ftsm_crane_control.nodes.recorder_node", "ftsm_crane_bridge.nodes.bridge_node"} <= set(modules)
    r = _blocked("import importlib\n" + "".join(f"importlib.import_module({m!r})\n" for m in modules))
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize(("code", "needs"), [
    ("from ftsm_crane_sim.tools.plotting import pyplot\npyplot()", "matplotlib"),
    ("import scipy.optimize", "scipy"),
])
def test_the_blocker_stops_what_needs_scipy_or_matplotlib(code: str, needs: str) -> None:
    r = _blocked(code)
    assert r.returncode != 0 and needs in r.stderr, r.stderr


def _blocked_executable(exe: str, where: Path) -> Path:
    """A copy of the console script `exe` (same module and function) with the blocker planted first."""
    (ep,) = importlib.metadata.entry_points(group="console_scripts", name=exe)
    module, func = ep.value.split(":")
    script = where / exe
    script.write_text(f"#!{sys.executable}\n{BLOCKER}from {module} import {func}\nsys.exit({func}())\n")
    script.chmod(0o755)
    return script


@pytest.fixture
def virtual_mcu(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], Path]]:
    """The crane (the simulator package's virtual MCU, scipy allowed) on a pseudo-terminal."""
    link = tmp_path / "mcu"
    with open(tmp_path / "virtual_mcu.log", "w") as err:
        proc = subprocess.Popen([str(Path(sys.executable).parent / "virtual_mcu"), "--link", str(link),
                                 "--epoch", "first-command", "--duration", str(RUN)],
                                stdout=subprocess.PIPE, stderr=err, text=True)
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("/dev/pts/"), (tmp_path / "virtual_mcu.log").read_text()
        yield proc, link
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(10)


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_controller_bridge_and_recorder_close_the_loop_without_scipy_or_matplotlib(
        start_node: Any, probe: Any, virtual_mcu: tuple[subprocess.Popen[str], Path], tmp_path: Path) -> None:
    mcu, link = virtual_mcu
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    exe = {name: str(_blocked_executable(name, bin_dir)) for name in ("serial_bridge", "ftsm_controller",
                                                                      "crane_recorder")}
    bag = tmp_path / "bag"
    recorder = start_node(exe["crane_recorder"], params={"bag": str(bag)})
    bridge = start_node(exe["serial_bridge"], params_file=config_path("ftsm_crane_bridge", "serial_bridge.yaml"),
                        params={"port": str(link), "autostart": True})
    controller = start_node(exe["ftsm_controller"], params_file=config_path("ftsm_crane_control", "ftsm.yaml"),
                            params={"enabled": True, "initial_target": TARGET})
    nodes = (recorder, bridge, controller)
    probe.spin_until(lambda: mcu.poll() is not None, 90.0, "the virtual MCU to finish its run",
                     lambda: "".join(n.describe() for n in nodes))
    assert mcu.returncode == 0
    assert all(n.running() for n in nodes), "".join(n.describe() for n in nodes)
    assert recorder.stop(15.0) == 0, recorder.describe()
    for n in nodes:
        assert "Traceback" not in n.output and "scipy" not in n.output, n.describe()

    from ftsm_crane_sim.tools.bag_reader import read_trace  # the analysis side may use the simulator

    trace = read_trace(bag)
    assert trace.u_cmd.size and abs(trace.u_cmd).max() > 1.0, "the controller's voltage reached the bag"
    assert abs(trace.x[-1] - TARGET) < 0.02 * TARGET, "the cart moved to the target through bridge and MCU"


def test_the_lab_packages_do_not_declare_scipy_or_matplotlib() -> None:
    root = Path(__file__).resolve().parents[1]
    for pkg in LAB_PACKAGES:
        name = pkg.__name__
        text = (root / name / "setup.py").read_text() + (root / name / "package.xml").read_text()
        assert "scipy" not in text and "matplotlib" not in text, name
