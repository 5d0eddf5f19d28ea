"""Upgrade an ncd-bench weight file of format 1 or 2 to format 3, once.

Formats 1 and 2 stored a model config without the keys added after the first weights, at the
values of before them; ncd-bench 0.1.0 filled them in on loading. Format 3 stores every key of
``ModelConfig``, and ``ncd_bench.models.network.load_model`` loads format 3 only. This script
holds the values the old loader filled in (:data:`FILLED_IN`) and writes the file again with
its config complete: the tensors are copied unchanged, so the upgraded file gives the same
network, and the same plans, as the old file did under 0.1.0. The config hash is that of the
complete config; the file's ``meta`` is kept, with ``upgraded_from`` (the old format and hash)
added.

Training checkpoints (``last.pt``) are not upgraded: a run resumes only from a checkpoint of
its own format; finish it with the version that started it, or start it again.

Usage::

    .venv/bin/python bench/upgrade_weights.py old.pt new.pt
    .venv/bin/python bench/upgrade_weights.py runs/ncd/model.pt      # in place
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import os
import sys
from pathlib import Path
from typing import Any

import torch

#: The format this script writes (``ncd_bench.models.network.WEIGHTS_FORMAT``).
NEW_FORMAT = 3
#: The formats it upgrades.
OLD_FORMATS = (1, 2)
#: What the loader of formats 1 and 2 filled into a stored config without these keys: the
#: values those files were trained with. Format 1 files grouped the nearest points in the
#: cylinder and ran one operation-head pass for all angles; the later sizes and options were
#: left out of a config at these values (so files from before them kept their hashes).
FILLED_IN: dict[str, Any] = {
    "light_decoder": False,
    "ncd_region": "gsr",
    "ncd_evidence": [],
    "ncd_evidence_points": 20_000,
    "detector": {
        "cylinder_sampling": "nearest",
        "angle_frames": False,
        "local_hidden": 64,
        "op_hidden": 256,
    },
}
#: Every other key of a format-2 config, at the defaults of ncd-bench 0.1.0 (what its loader
#: used for a key the file did not hold; the files written by 0.1.0 hold all of them).
DEFAULTS_0_1_0: dict[str, Any] = {
    "grid": {"origin": [-0.24, -0.24, -0.02], "voxel": 0.01, "shape": [48, 48, 32]},
    "fine_channels": 16,
    "channels": [32, 64, 96],
    "coarse_channels": 32,
    "detector": {
        "num_views": 300,
        "num_angles": 12,
        "depths": [0.01, 0.02, 0.03, 0.04],
        "point_channels": 64,
        "cylinder_radius": 0.05,
        "cylinder_height": [0.02, 0.04],
        "cylinder_samples": 64,
        "local_channels": 128,
    },
    "ncd_frequencies": 8,
    "ncd_hidden": [360, 512, 512, 256],
}


def config_hash(config: dict[str, Any]) -> str:
    """The hash a weight file stores of its config: SHA-256 (16 hex digits) of its canonical
    JSON (``ncd_bench.models.network.config_hash``)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over``'s keys over ``base``'s, mappings key by key."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def complete_config(stored: dict[str, Any]) -> dict[str, Any]:
    """A format-1 or format-2 config with every key, at the values the old loader gave it."""
    return _merged(_merged(DEFAULTS_0_1_0, FILLED_IN), stored)


def upgraded_blob(blob: Any, name: str = "weights") -> dict[str, Any]:
    """The format-3 contents of a loaded format-1 or format-2 weight file.

    Raises:
        ValueError: not a weight file, not of format 1 or 2, or a config hash that does not
            match its config.
    """
    if not isinstance(blob, dict) or not {"config", "state_dict"} <= set(blob):
        raise ValueError(f"{name}: not an ncd-bench weight file (no config or state_dict)")
    fmt = blob.get("format")
    if fmt not in OLD_FORMATS:
        raise ValueError(f"{name}: weight format {fmt}; this script upgrades {OLD_FORMATS}")
    stored = blob["config"]
    if config_hash(stored) != blob.get("config_hash"):
        raise ValueError(
            f"{name}: config hash {blob.get('config_hash')} does not match its config "
            f"({config_hash(stored)}): not upgraded"
        )
    config = complete_config(stored)
    meta = dict(blob.get("meta") or {})
    meta["upgraded_from"] = {"format": fmt, "config_hash": blob["config_hash"]}
    return {
        "format": NEW_FORMAT,
        "config": config,
        "config_hash": config_hash(config),
        "state_dict": blob["state_dict"],
        "meta": meta,
    }


def upgrade(src: Path, dst: Path | None = None) -> Path | None:
    """Upgrade ``src`` into ``dst`` (default: ``src`` itself, replaced atomically); returns the
    path written, or None when ``src`` is already of :data:`NEW_FORMAT` (nothing written).

    Raises:
        ValueError: see :func:`upgraded_blob`.
    """
    dst = dst or src
    blob = torch.load(src, map_location="cpu", weights_only=True)
    if isinstance(blob, dict) and blob.get("format") == NEW_FORMAT:
        return None
    new = upgraded_blob(blob, str(src))
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.upgrading")
    torch.save(new, tmp)
    os.replace(tmp, dst)
    return dst


def _check(src_blob: dict[str, Any], path: Path) -> str:
    """Load the upgraded file with ncd-bench, if it is importable: its tensors must be the old
    file's, bit for bit."""
    try:
        from ncd_bench.models.network import load_model
    except ImportError:
        return "(ncd-bench not importable here: not loaded)"
    model, _ = load_model(path)
    state = model.state_dict()
    same = state.keys() == src_blob["state_dict"].keys() and all(
        torch.equal(state[k], v) for k, v in src_blob["state_dict"].items()
    )
    if not same:
        raise SystemExit(f"error: {path} loads with other tensors than the old file")
    return "loads with ncd-bench, the same tensors"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("src", type=Path, metavar="IN.pt", help="a weight file of format 1 or 2")
    parser.add_argument(
        "dst", type=Path, nargs="?", metavar="OUT.pt", help="where to write (default: IN.pt)"
    )
    args = parser.parse_args(argv)
    if not args.src.is_file():
        print(f"error: no file {args.src}", file=sys.stderr)
        return 2
    old = torch.load(args.src, map_location="cpu", weights_only=True)
    try:
        written = upgrade(args.src, args.dst)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if written is None:
        print(f"{args.src}: already format {NEW_FORMAT}; nothing to do")
        return 0
    new = torch.load(written, map_location="cpu", weights_only=True)
    filled = sorted(
        [k for k in new["config"] if k not in old["config"]]
        + [f"detector.{k}" for k in new["config"]["detector"] if k not in old["config"]["detector"]]
    )
    print(
        f"{args.src} (format {old['format']}, config {old['config_hash']}) -> {written} "
        f"(format {NEW_FORMAT}, config {new['config_hash']}); filled in: "
        f"{', '.join(filled) or 'nothing'}; {_check(old, written)}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
