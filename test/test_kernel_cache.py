"""The compiled kernel's on-disk cache works where the packages are installed read-only (a ROS
install): the first process compiles into a per-user cache, later ones load from it."""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import ftsm_crane_control
import ftsm_crane_sim

PROBE = """
import json, sys, time
t = time.perf_counter()
from ftsm_crane_control.core import kernel
if sys.argv[1] == "warm":
    kernel.warm_up()
s = kernel.loop_step.stats
print(json.dumps({"dir": kernel.CACHE_DIR, "hits": sum(s.cache_hits.values()), "misses": sum(s.cache_misses.values()),
                  "seconds": time.perf_counter() - t}))
"""


def _install(root: Path) -> Path:
    site = root / "site-packages"
    for pkg in (ftsm_crane_control, ftsm_crane_sim):
        src = Path(pkg.__file__).parent
        shutil.copytree(src, site / src.name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return site


def _can_mount_read_only() -> bool:
    if os.geteuid() != 0 or not shutil.which("unshare"):
        return False
    probe = subprocess.run(["unshare", "-m", "sh", "-c", "mount --bind / / && mount -o remount,bind,ro / /"],
                           capture_output=True)
    return probe.returncode == 0


ROOT = os.geteuid() == 0


def _run(site: Path, home: Path, tmp: Path, read_only: list[Path], what: str = "warm") -> dict[str, object]:
    """PROBE in a fresh interpreter with `read_only` folders not writable (by permissions, or for
    root, whom permissions do not stop, by read-only bind mounts in a private mount namespace)."""
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "PYTHONPATH")}
    env.update(PYTHONPATH=str(site), HOME=str(home), TMPDIR=str(tmp), PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-c", PROBE, what]
    if ROOT:
        mounts = " && ".join(f"mount --bind {p} {p} && mount -o remount,bind,ro {p} {p}" for p in read_only)
        cmd = ["unshare", "-m", "sh", "-c", f'{mounts} && exec "$@"', "sh", *cmd]
    else:
        for p in read_only:
            for path in [p, *p.rglob("*")]:
                path.chmod(path.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    try:
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    finally:
        for p in read_only:
            for path in [p, *p.rglob("*")]:
                path.chmod(path.stat().st_mode | stat.S_IWUSR)
    assert out.returncode == 0, out.stderr[-3000:]
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


@pytest.mark.timeout(900)
@pytest.mark.skipif(ROOT and not _can_mount_read_only(), reason="root needs read-only bind mounts (unshare -m)")
def test_a_read_only_install_compiles_once_into_a_user_cache(tmp_path: Path) -> None:
    site = _install(tmp_path)
    home, tmp = tmp_path / "home", tmp_path / "tmp"
    home.mkdir()
    tmp.mkdir()
    user_cache = home / ".cache" / "numba"
    first = _run(site, home, tmp, [site])
    assert first["misses"] == 1 and first["hits"] == 0
    assert str(first["dir"]).startswith(str(user_cache)), first
    assert any(user_cache.rglob("*.nbi")), "no cache index written"
    assert not list(site.rglob("__pycache__"))  # nothing written into the install
    later = _run(site, home, tmp, [site])
    assert later["misses"] == 0 and later["hits"] == 1, later
    print(f"first start {first['seconds']:.2f} s (compile), later {later['seconds']:.2f} s (cache)")
    # Not even the home directory writable: a per-user folder in the temporary directory.
    shutil.rmtree(user_cache)
    fallback = _run(site, home, tmp, [site, home], "dir")
    assert str(fallback["dir"]).startswith(str(tmp)), fallback
