"""firmware.py builds the C firmware once per content into a cache, from a source tree or an install."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import zipfile
from pathlib import Path

import pytest

from ftsm_crane_bridge.core import firmware
from ftsm_crane_bridge.core.firmware import FIRMWARE_HEADERS, FIRMWARE_SOURCES, FirmwareError
from ftsm_crane_control.core.law import ControllerConfig, SlidingModeController

PKG_DIR = Path(__file__).resolve().parents[1]


@pytest.fixture
def sources(tmp_path: Path) -> Path:
    src = tmp_path / "src"
    src.mkdir()
    for name in (*FIRMWARE_SOURCES, *FIRMWARE_HEADERS):
        shutil.copy(PKG_DIR / "firmware" / name, src / name)
    return src


@pytest.fixture
def compiler() -> list[str]:
    try:
        return firmware.find_compiler()
    except FirmwareError as exc:
        pytest.skip(str(exc))


def listing(d: Path) -> list[tuple[str, int]]:
    return sorted((str(p.relative_to(d)), p.stat().st_mtime_ns) for p in d.rglob("*"))


def test_source_tree_is_found() -> None:
    assert firmware.firmware_dir() == PKG_DIR / "firmware"


def test_built_once_per_content_and_never_into_the_sources(sources: Path, tmp_path: Path,
                                                           compiler: list[str]) -> None:
    cache = tmp_path / "cache"
    before = listing(sources)
    lib = firmware.build_library(source_dir=sources, cache=cache, compiler=compiler)
    mtime = lib.stat().st_mtime_ns
    assert firmware.build_library(source_dir=sources, cache=cache, compiler=compiler) == lib
    assert lib.stat().st_mtime_ns == mtime  # not rebuilt
    with open(sources / "ftsm_law.c", "a") as fh:
        fh.write("/* changed */\n")
    changed = firmware.build_library(source_dir=sources, cache=cache, compiler=compiler)
    assert changed != lib and changed.is_file()
    assert [n for n, _ in listing(sources)] == [n for n, _ in before]  # nothing written beside the sources
    assert not [p for p in cache.iterdir() if p.name.endswith(".tmp")]


def test_unwritable_cache_falls_back_to_a_temporary_directory(sources: Path, tmp_path: Path,
                                                              compiler: list[str],
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("")  # a file where the cache directory should be: mkdir fails even for root
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    lib = firmware.build_library(source_dir=sources, cache=blocker / "cache", compiler=compiler)
    assert lib.parent.parent == tmp_path / "tmp"


def test_cache_location_follows_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("FTSM_CRANE_CACHE", str(tmp_path / "a"))
    assert firmware.cache_dir() == tmp_path / "a"
    monkeypatch.delenv("FTSM_CRANE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert firmware.cache_dir() == tmp_path / "xdg" / "ftsm_crane"


def test_no_compiler_is_a_clear_error(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))  # an empty directory
    with pytest.raises(FirmwareError, match=r"no C compiler found .* install one"):
        firmware.build_library(cache=tmp_path / "cache")
    monkeypatch.setenv("CC", "no-such-cc --flag")
    with pytest.raises(FirmwareError, match=r"CC='no-such-cc --flag' names no program"):
        firmware.find_compiler()


def test_compiler_errors_are_reported(sources: Path, tmp_path: Path, compiler: list[str]) -> None:
    with open(sources / "ftsm_law.c", "a") as fh:
        fh.write("static int unused_variable_in_strict_mode(void) { int x; return 0; }\n")
    with pytest.raises(FirmwareError, match=r"(?s)building the firmware library failed.*-Werror.*unused"):
        firmware.build_library(source_dir=sources, cache=tmp_path / "cache", compiler=compiler)
    assert not list((tmp_path / "cache").iterdir())


def test_missing_sources_are_reported(tmp_path: Path) -> None:
    with pytest.raises(FirmwareError, match="cannot read firmware source"):
        firmware.build_library(source_dir=tmp_path, cache=tmp_path / "cache", compiler=["cc"])


def test_an_installed_wheel_builds_from_its_share_files(tmp_path: Path, compiler: list[str]) -> None:
    """pip-built wheel, unpacked as an install would lay it out; the library goes to the user cache."""
    pkg = tmp_path / "pkg"
    shutil.copytree(PKG_DIR, pkg, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__", "test"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(tmp_path / "wheel"), str(pkg)], check=True, capture_output=True, timeout=300)
    (wheel,) = (tmp_path / "wheel").glob("*.whl")
    site, prefix = tmp_path / "site", tmp_path / "prefix"
    with zipfile.ZipFile(wheel) as z:
        for name in z.namelist():
            head, _, rest = name.partition(".data/data/")
            target = prefix / rest if rest else site / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(z.read(name))
    shipped = {p.name for p in (prefix / "share" / "ftsm_crane_bridge" / "firmware").iterdir()}
    assert {*FIRMWARE_SOURCES, *FIRMWARE_HEADERS, "README.md"} <= shipped
    before = listing(site) + listing(prefix)
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(site)!r})
        sys.prefix = {str(prefix)!r}
        from ftsm_crane_bridge.core import firmware
        assert firmware.__file__.startswith({str(site)!r}), firmware.__file__
        print(firmware.firmware_dir())
        law = firmware.FirmwareLaw(firmware.FirmwareLawSettings())
        print(repr(law.compute(0.1, 0.05, 0.2, -0.1, 1.5).u))
    """)
    env = {k: v for k, v in os.environ.items() if k != "AMENT_PREFIX_PATH"}
    env["FTSM_CRANE_CACHE"] = str(tmp_path / "cache")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300,
                            check=False)
    assert result.returncode == 0, result.stderr
    where, u = result.stdout.split()
    assert Path(where) == prefix / "share" / "ftsm_crane_bridge" / "firmware"
    assert float(u) == SlidingModeController(ControllerConfig()).compute(0.1, 0.05, 0.2, -0.1, 1.5).u
    assert listing(site) + listing(prefix) == before  # the install is never written to
    assert list((tmp_path / "cache").glob("libftsm_firmware-*.so"))
