"""Each package declares exactly what it imports: ROS packages in package.xml, Python ones in setup.py;
and the imports point one way: between the packages control <- bridge <- sim, inside each package
core <- tools <- nodes, with a core free of rclpy, launch and plotting.

The imports are read with an ast walk of the package's modules and launch files (plus the packages
its launch files start); the standard library and the package itself are left out. A package's own
tests follow the same direction; tests across packages live in the top-level test/.
"""

from __future__ import annotations

import ast
import importlib
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ftsm_crane_control", "ftsm_crane_bridge", "ftsm_crane_sim")  # each may use those before it
LAYERS = ("core", "tools", "nodes")  # each may use those before it; errors.py and __init__.py count as core
# What the core of every package must do without: ROS, launch, plots, optimisers.
NOT_IN_CORE = {"rclpy", "launch", "launch_ros", "matplotlib", "scipy"}
# Python (PyPI) modules -> (setup.py requirement, rosdep key in package.xml or None when rosdep has none)
PYTHON = {
    "numpy": ("numpy", "python3-numpy"),
    "numba": ("numba", "python3-numba"),
    "yaml": ("PyYAML", "python3-yaml"),
    "scipy": ("scipy", "python3-scipy"),
    "matplotlib": ("matplotlib", "python3-matplotlib"),
    "serial": ("pyserial", "python3-serial"),
    "rosbags": ("rosbags", None),
    "mcap": ("mcap", None),
}


def _imports(pkg: str) -> tuple[set[str], set[str]]:
    """(top-level modules imported, packages started by the launch files)."""
    files = list((ROOT / pkg / pkg).rglob("*.py")) + list((ROOT / pkg / "launch").glob("*.py"))
    mods: set[str] = set()
    launched: set[str] = set()
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                mods |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods.add(node.module.split(".")[0])
            elif isinstance(node, ast.keyword) and node.arg == "package" and isinstance(node.value, ast.Constant):
                launched.add(str(node.value.value))
    return {m for m in mods if m not in sys.stdlib_module_names and m not in ("__future__", pkg)}, launched - {pkg}


def _module_imports(f: Path) -> set[str]:
    """Every module `f` imports (full dotted names, including imports inside functions)."""
    mods: set[str] = set()
    for node in ast.walk(ast.parse(f.read_text(), str(f))):
        if isinstance(node, ast.Import):
            mods |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            mods |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    return mods


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 and parts[1] in LAYERS else "core"


def _exec_depends(pkg: str) -> set[str]:
    root = ET.parse(ROOT / pkg / "package.xml").getroot()
    return {e.text.strip() for e in root.iter() if e.tag in ("exec_depend", "depend") and e.text}


def _install_requires(pkg: str) -> set[str]:
    tree = ast.parse((ROOT / pkg / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "install_requires":
            return {str(ast.literal_eval(e)) for e in node.value.elts} - {"setuptools"}  # type: ignore[attr-defined]
    return set()


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_xml_declares_exactly_the_ros_packages_it_uses(pkg: str) -> None:
    mods, launched = _imports(pkg)
    ros = (mods - set(PYTHON)) | launched
    declared = {d for d in _exec_depends(pkg) if not d.startswith("python3-")}
    assert declared == ros, f"{pkg}/package.xml: missing {sorted(ros - declared)}, unused {sorted(declared - ros)}"


@pytest.mark.parametrize("pkg", PACKAGES)
def test_setup_py_and_package_xml_declare_exactly_the_python_packages_it_imports(pkg: str) -> None:
    mods, _ = _imports(pkg)
    used = mods & set(PYTHON)
    assert _install_requires(pkg) == {PYTHON[m][0] for m in used}, f"{pkg}/setup.py install_requires"
    keys = {d for d in _exec_depends(pkg) if d.startswith("python3-")}
    assert keys == {PYTHON[m][1] for m in used if PYTHON[m][1]}, f"{pkg}/package.xml python3-* keys"


def test_every_python_dependency_is_pinned_in_requirements() -> None:
    pinned = {line.split("==")[0].strip().lower() for line in (ROOT / "requirements.txt").read_text().splitlines()
              if "==" in line and not line.startswith("#")}
    needed = {req.lower() for pkg in PACKAGES for req in _install_requires(pkg)}
    assert needed <= pinned, sorted(needed - pinned)


@pytest.mark.parametrize("pkg", PACKAGES)
def test_a_package_imports_and_launches_only_the_packages_below_it(pkg: str) -> None:
    mods, launched = _imports(pkg)
    above = set(PACKAGES[PACKAGES.index(pkg) + 1:])
    assert not (mods | launched) & above, f"{pkg} imports or launches {sorted((mods | launched) & above)}"


@pytest.mark.parametrize("pkg", PACKAGES)
def test_a_package_s_own_tests_use_only_the_packages_below_it(pkg: str) -> None:
    # so each package tests alone, as colcon tests it; tests across packages live in the top-level test/
    above = set(PACKAGES[PACKAGES.index(pkg) + 1:])
    wrong = [f"{f.relative_to(ROOT)} imports {m}" for f in sorted((ROOT / pkg / "test").rglob("*.py"))
             for m in sorted(_module_imports(f)) if m.split(".")[0] in above]
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("pkg", PACKAGES)
def test_inside_a_package_core_tools_and_nodes_import_downwards_only(pkg: str) -> None:
    wrong = []
    for f in sorted((ROOT / pkg / pkg).rglob("*.py")):
        rel = f.relative_to(ROOT / pkg)
        own = _layer(".".join(rel.with_suffix("").parts))
        for m in sorted(_module_imports(f)):
            top = m.split(".")[0]
            if top in PACKAGES and LAYERS.index(_layer(m)) > LAYERS.index(own):
                wrong.append(f"{rel} ({own}) imports {m} ({_layer(m)})")
            if own == "core" and top in NOT_IN_CORE:
                wrong.append(f"{rel} (core) imports {m}")
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_public_name_of_a_package_resolves(pkg: str) -> None:
    # the packages' __init__ import their core modules lazily, by name: a moved module breaks only here
    module = importlib.import_module(pkg)
    for name in getattr(module, "__all__", ()):
        assert getattr(module, name) is not None, f"{pkg}.{name}"
