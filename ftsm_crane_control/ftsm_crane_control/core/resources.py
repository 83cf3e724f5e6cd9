"""Locate the shipped parameter files in an installed (colcon) or source checkout."""

from __future__ import annotations

from pathlib import Path

from ftsm_crane_control.errors import ControlError

__all__ = ["config_path"]


def config_path(package: str, name: str) -> Path:
    """`share/<package>/config/<name>` when installed, else the source tree's `<package>/config/`."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            candidate = Path(get_package_share_directory(package)) / "config" / name
            if candidate.exists():
                return candidate
        except (PackageNotFoundError, OSError):  # OSError: no AMENT_PREFIX_PATH (plain venv)
            pass
    except ImportError:
        pass
    import importlib.util

    spec = importlib.util.find_spec(package)
    if spec is None or spec.origin is None:
        raise ControlError(f"package {package} is not installed; run ./dev.sh setup")
    candidate = Path(spec.origin).resolve().parents[1] / "config" / name
    if not candidate.exists():
        raise ControlError(f"no parameter file {name} in {candidate.parent}")
    return candidate
