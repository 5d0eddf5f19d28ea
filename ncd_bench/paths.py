"""Where the project's own data folders are: the task configs, the robot's MJCF, the YCB manifest.

They live at the top of a source checkout (``tasks/``, ``assets/ur10_robotiq/``,
``assets/ycb/``), where a reader expects them. A wheel (``pip install .`` or from a git URL) has
no checkout: ``pyproject.toml`` packs the same folders as ``ncd_bench/_data/<name>``. This module
is the one place that knows both.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["project_data_dir"]

_PACKAGE = Path(__file__).resolve().parent
#: Checkout folder (relative to the checkout's root) -> name inside an installed wheel.
_FOLDERS = {
    "tasks": "tasks",
    "assets/ur10_robotiq": "ur10_robotiq",
    "assets/ycb": "ycb",
}


def project_data_dir(folder: str) -> Path:
    """The folder ``folder`` (a key of the checkout layout, e.g. ``"tasks"``): the checkout's
    when the package runs from one, else the wheel's copy (which may be missing only in a
    broken install; callers name the missing file)."""
    if folder not in _FOLDERS:
        raise KeyError(f"unknown project data folder {folder!r}; known: {', '.join(_FOLDERS)}")
    checkout = _PACKAGE.parent / folder
    if checkout.is_dir():
        return checkout
    return _PACKAGE / "_data" / _FOLDERS[folder]
