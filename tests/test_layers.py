"""The layers hold: the import contracts of pyproject.toml (``lint-imports``), and what a process
that imports the policy API or the training code loads (docs/architecture.md)."""

from __future__ import annotations

import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser as a package
    tomllib = pytest.importorskip("tomli")

ROOT = Path(__file__).resolve().parents[1]
#: import-linter's command, installed next to this interpreter (the venv's bin/).
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")
#: The geometry core (docs/architecture.md): the grasp, the GSR and the exact collision check,
#: the analytic labels and their parts, the regularizers, distances, kinematics.
GEOMETRY_CORE = (
    "grasp",
    "gsr",
    "collision",
    "collision_culling",
    "scene_collision",
    "labels",
    "label_config",
    "label_candidates",
    "scene_geometry",
    "force_closure",
    "mesh_slicing",
    "regularizers",
    "proximity",
    "kinematics",
)
#: Data made without the simulator, beside the shards: a shard's per-point labels, NCD pairs.
SIMULATOR_FREE_DATA = ("point_labels", "ncd_pairs")


def _env() -> dict[str, str]:
    # this checkout's package, whichever copy is installed
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path}


def test_the_import_contracts_hold() -> None:
    if not LINT_IMPORTS.is_file():
        pytest.skip(
            f"import-linter is not installed ({LINT_IMPORTS} missing; pip install -e '.[dev]')"
        )
    done = subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"],
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, (
        f"lint-imports failed:\n{done.stdout[-6000:]}\n{done.stderr[-2000:]}"
    )
    assert "0 broken" in done.stdout


def _contracts() -> dict[str, dict]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    return {c["id"]: c for c in config["contracts"]}


def test_every_top_level_module_is_in_a_layer() -> None:
    # The layers contract is not exhaustive: a module it does not list is not checked at all.
    listed = {
        name.strip()
        for layer in _contracts()["layers"]["layers"]
        for name in layer.replace("|", ":").split(":")
    }
    modules = {m.name for m in pkgutil.iter_modules([str(ROOT / "ncd_bench")])}
    assert modules - listed == set(), "modules in no layer of pyproject.toml"
    assert listed - modules == set(), "layers name modules that do not exist"


def test_the_geometry_core_is_the_layer_and_the_contract() -> None:
    contracts = _contracts()
    layer = next(x for x in contracts["layers"]["layers"] if "collision" in x.split(" : "))
    assert set(layer.split(" : ")) == set(GEOMETRY_CORE)
    core = {m.removeprefix("ncd_bench.") for m in contracts["geometry-core"]["source_modules"]}
    assert core == {*GEOMETRY_CORE, "gripper"}
    mujoco_free = {m.removeprefix("ncd_bench.") for m in contracts["mujoco-free"]["source_modules"]}
    assert set(SIMULATOR_FREE_DATA) <= mujoco_free


def test_the_geometry_core_and_the_simulator_free_data_load_no_mujoco() -> None:
    names = ", ".join(f"ncd_bench.{m}" for m in (*GEOMETRY_CORE, *SIMULATOR_FREE_DATA))
    assert _loaded_after(f"import {names}", ("mujoco",)) == {"mujoco": False}


def _loaded_after(statement: str, modules: tuple[str, ...]) -> dict[str, bool]:
    """Which of ``modules`` a fresh interpreter has loaded after ``statement``."""
    code = f"import sys\n{statement}\nprint(' '.join(str(m in sys.modules) for m in {modules!r}))"
    done = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    flags = done.stdout.split()
    return dict(zip(modules, (f == "True" for f in flags), strict=True))


def test_the_policy_api_loads_neither_mujoco_nor_torch() -> None:
    loaded = _loaded_after("import ncd_bench.policy_api", ("mujoco", "torch"))
    assert loaded == {"mujoco": False, "torch": False}


def test_naming_the_policies_imports_none_of_them() -> None:
    loaded = _loaded_after(
        "from ncd_bench.policy_api import available_policies\nassert 'ncd' in available_policies()",
        ("mujoco", "torch", "ncd_bench.policies", "ncd_bench.models.policy"),
    )
    assert not any(loaded.values()), loaded


def test_training_code_and_shards_load_no_mujoco() -> None:
    loaded = _loaded_after("import ncd_bench.models.train, ncd_bench.shards", ("mujoco",))
    assert loaded == {"mujoco": False}
