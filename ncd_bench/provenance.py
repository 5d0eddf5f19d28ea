"""What a run ran on: package versions, the checkout's git revision, the CPU.

Plain facts about this process, for ``run.json`` (:mod:`ncd_bench.runner` decides which of them
results depend on). Nothing here imports the simulator or torch.
"""

from __future__ import annotations

import platform
import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import ncd_bench

#: The packages whose versions a run records, by distribution name (ncd-bench's own is
#: ``ncd_bench.__version__``, the code that runs, not whichever copy pip installed).
RECORDED_PACKAGES = ("mujoco", "torch", "numpy")
#: Longest wait for one ``git`` call [s]: a checkout on a slow file system must not stall a run.
_GIT_TIMEOUT = 10.0


def package_versions() -> dict[str, str | None]:
    """The versions of :data:`RECORDED_PACKAGES` and ``ncd-bench``; None: not installed."""
    out: dict[str, str | None] = {}
    for name in RECORDED_PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    out["ncd-bench"] = ncd_bench.__version__
    return out


def _git(checkout: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(
            ["git", "-C", str(checkout), *args],
            capture_output=True,
            text=True,
            timeout=_GIT_TIMEOUT,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):  # no git, not a checkout, too slow
        return None
    return done.stdout.strip()


def git_revision() -> str | None:
    """The commit of the git checkout that holds the running ``ncd_bench`` package, with
    ``-dirty`` when tracked files differ from it; None outside such a checkout (an installed
    wheel, no ``git``), also when the package lies inside some other repository."""
    package = Path(ncd_bench.__file__).resolve().parent
    top = _git(package, "rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != package.parent:
        return None
    revision = _git(package, "rev-parse", "HEAD")
    if not revision:
        return None
    changes = _git(package, "status", "--porcelain", "--untracked-files=no")
    return revision + ("-dirty" if changes else "")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows of it."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, sep, value = line.partition(":")
                # x86: "model name"; some ARM kernels: "Model" or "Hardware"
                if sep and key.strip() in ("model name", "Model", "Hardware") and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"
