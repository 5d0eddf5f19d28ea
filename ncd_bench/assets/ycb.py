"""YCB objects: the manifest of facts, importing a local copy, and fetching the official archives.

The repository stores no YCB data, only ``assets/ycb/manifest.yaml`` (ids, names, published
masses, the download URL pattern). Meshes come from a local folder in the official google_16k
layout, ``<id>/google_16k/textured.obj``, which :func:`fetch_ycb` produces from the official
archives when the network allows, and :func:`import_ycb` processes into the cache.
"""

from __future__ import annotations

import math
import re
import shutil
import tarfile
import tempfile
import urllib.error
import urllib.request
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import yaml

from ..exceptions import AssetError, ConfigError, OfflineError, UnknownObjectError
from ..paths import project_data_dir

__all__ = [
    "YcbObject",
    "YcbManifest",
    "load_manifest",
    "manifest_path",
    "resolve_ids",
    "fetch_ycb",
    "find_mesh",
]

_TOP_KEYS = {"format", "set", "source", "license", "url_pattern", "mesh_path", "scale", "objects"}
_REQUIRED_TOP = {"format", "set", "url_pattern", "mesh_path", "scale", "objects"}
_OBJECT_KEYS = {"name", "mass", "scale", "notes"}
_ID_RE = re.compile(r"^\d{3}_[a-z0-9_]+$")


@dataclass(frozen=True)
class YcbObject:
    """One manifest row."""

    id: str
    name: str
    mass: float  # kg, from the YCB published mass table
    scale: float  # metres per mesh unit
    notes: str | None = None


@dataclass(frozen=True)
class YcbManifest:
    """The parsed ``assets/ycb/manifest.yaml``."""

    set_name: str
    url_pattern: str
    mesh_path: str
    objects: dict[str, YcbObject]
    source: str = ""
    license: str = ""

    def url(self, object_id: str) -> str:
        """The official archive URL of one object."""
        return self.url_pattern.format(id=object_id)


def manifest_path() -> Path:
    """``assets/ycb/manifest.yaml`` of the checkout (or its copy in an installed wheel)."""
    return project_data_dir("assets/ycb") / "manifest.yaml"


def _positive(value: Any, where: str) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ConfigError(f"{where} must be a positive number, got {value!r}")
    return float(value)


def parse_manifest(data: Any, where: str = "YCB manifest") -> YcbManifest:
    """Validate a loaded manifest mapping; raises :class:`ConfigError` naming the bad key."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping at the top level")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}; valid keys: {sorted(_TOP_KEYS)}")
    missing = sorted(_REQUIRED_TOP - set(data))
    if missing:
        raise ConfigError(f"{where}: missing keys {missing}")
    if data["format"] != 1:
        raise ConfigError(f"{where}: unsupported format {data['format']!r} (expected 1)")
    for key in ("set", "url_pattern", "mesh_path"):
        if not isinstance(data[key], str) or not data[key]:
            raise ConfigError(f"{where}: {key} must be a non-empty string")
    for key in ("url_pattern", "mesh_path"):
        if "{id}" not in data[key]:
            raise ConfigError(f"{where}: {key} must contain '{{id}}'")
    scale = _positive(data["scale"], f"{where}: scale")
    if not isinstance(data["objects"], dict) or not data["objects"]:
        raise ConfigError(f"{where}: objects must be a non-empty mapping")
    objects: dict[str, YcbObject] = {}
    for oid, row in data["objects"].items():
        at = f"{where}: objects.{oid}"
        if not isinstance(oid, str) or not _ID_RE.match(oid):
            raise ConfigError(
                f"{at}: ids look like '025_mug' (three digits, underscore, lowercase name)"
            )
        if not isinstance(row, dict):
            raise ConfigError(f"{at}: expected a mapping with name and mass")
        bad = sorted(set(row) - _OBJECT_KEYS)
        if bad:
            raise ConfigError(f"{at}: unknown keys {bad}; valid keys: {sorted(_OBJECT_KEYS)}")
        if "name" not in row or "mass" not in row:
            raise ConfigError(f"{at}: name and mass are required")
        if row["name"] != oid[4:]:
            raise ConfigError(
                f"{at}: name {row['name']!r} does not match the id (expected {oid[4:]!r})"
            )
        notes = row.get("notes")
        if notes is not None and not isinstance(notes, str):
            raise ConfigError(f"{at}: notes must be a string")
        objects[oid] = YcbObject(
            id=oid,
            name=row["name"],
            mass=_positive(row["mass"], f"{at}.mass"),
            scale=_positive(row.get("scale", scale), f"{at}.scale"),
            notes=notes,
        )
    return YcbManifest(
        set_name=data["set"],
        url_pattern=data["url_pattern"],
        mesh_path=data["mesh_path"],
        objects=dict(sorted(objects.items())),
        source=str(data.get("source", "")),
        license=str(data.get("license", "")),
    )


@lru_cache(maxsize=4)
def _load_manifest_cached(path: str, mtime: float) -> YcbManifest:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise AssetError(f"YCB manifest not found: {path} ({exc})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML: {exc}") from exc
    return parse_manifest(data, where=str(path))


def load_manifest(path: Path | None = None) -> YcbManifest:
    """Load and validate the YCB manifest (default: the repository's)."""
    p = Path(path) if path is not None else manifest_path()
    try:
        mtime = p.stat().st_mtime
    except OSError as exc:
        raise AssetError(f"YCB manifest not found: {p}") from exc
    return _load_manifest_cached(str(p), mtime)


def resolve_ids(manifest: YcbManifest, ids: Sequence[str] | None) -> list[str]:
    """Map user-given ids or short names ('025_mug' or 'mug') to manifest ids."""
    if ids is None:
        return list(manifest.objects)
    if isinstance(ids, str):
        ids = [ids]
    by_name = {o.name: o.id for o in manifest.objects.values()}
    out: list[str] = []
    for given in ids:
        oid = given if given in manifest.objects else by_name.get(given)
        if oid is None:
            raise UnknownObjectError(
                f"unknown YCB object {given!r}; valid ids: {', '.join(manifest.objects)}"
            )
        if oid not in out:
            out.append(oid)
    return out


def find_mesh(src_dir: Path, manifest: YcbManifest, object_id: str) -> Path | None:
    """The mesh of ``object_id`` under ``src_dir``: official layout, or ``<id>/textured.obj``."""
    for candidate in (
        src_dir / manifest.mesh_path.format(id=object_id),
        src_dir / object_id / "textured.obj",
    ):
        if candidate.is_file():
            return candidate
    return None


def _offline_message(url: str, reason: object) -> str:
    return (
        f"could not download {url} ({reason}). This machine cannot reach the YCB server. "
        "Download the *_google_16k.tgz archives on a machine with internet access, extract "
        "them into one folder (giving <id>/google_16k/textured.obj) and run "
        "`ncd-bench assets import-ycb DIR` on it."
    )


def _safe_extract(archive: Path, dest: Path) -> None:
    """Extract a tgz refusing absolute paths, '..', links and devices (untrusted archive)."""
    with tarfile.open(archive, "r:*") as tar:
        if hasattr(tarfile, "data_filter"):  # Python >= 3.11.4 / 3.12: the stdlib's checks
            tar.extractall(dest, filter="data")
            return
        root = dest.resolve()
        members = []
        for m in tar.getmembers():
            target = (dest / m.name).resolve()
            if not (m.isfile() or m.isdir()) or (root not in target.parents and target != root):
                raise AssetError(f"{archive}: refusing unsafe archive member {m.name!r}")
            members.append(m)
        tar.extractall(dest, members=members)  # noqa: S202 - members checked above


def _download(url: str, path: Path, timeout: float) -> None:
    """``url`` into ``path``: :class:`OfflineError` when the server cannot be reached, an
    :class:`AssetError` for an HTTP error status or a local write failure."""
    try:
        response = urllib.request.urlopen(url, timeout=timeout)
    except urllib.error.HTTPError as exc:  # reached, but refused
        raise AssetError(f"{url}: the server answered HTTP {exc.code} ({exc.reason})") from None
    except (urllib.error.URLError, TimeoutError, ConnectionError, OSError) as exc:
        raise OfflineError(_offline_message(url, getattr(exc, "reason", exc))) from exc
    with response:
        try:
            fh = open(path, "wb")  # noqa: SIM115 - two failure kinds, told apart below
        except OSError as exc:
            raise AssetError(f"cannot write {path}: {exc}") from None
        with fh:
            while True:
                try:
                    chunk = response.read(1 << 20)
                except (TimeoutError, ConnectionError, OSError) as exc:
                    raise OfflineError(_offline_message(url, exc)) from exc
                if not chunk:
                    break
                try:
                    fh.write(chunk)
                except OSError as exc:
                    raise AssetError(f"cannot write {path}: {exc}") from None


def fetch_ycb(ids: Sequence[str] | None, dest: Path, *, timeout: float = 30) -> Path:
    """Download and extract the official google_16k archives of ``ids`` (None: all) to ``dest``.

    Objects already present in ``dest`` are skipped. Returns ``dest``, ready for
    :func:`import_ycb`. Raises :class:`OfflineError` (naming the URL) when the server cannot
    be reached.
    """
    manifest = load_manifest()
    dest = Path(dest)
    todo = [oid for oid in resolve_ids(manifest, ids) if find_mesh(dest, manifest, oid) is None]
    if not todo:
        return dest
    try:
        dest.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise AssetError(f"cannot create the download folder {dest}: {exc}") from None
    for oid in todo:
        url = manifest.url(oid)
        with tempfile.TemporaryDirectory(prefix=".ycb-", dir=dest) as tmp:
            archive = Path(tmp) / f"{oid}_google_16k.tgz"
            _download(url, archive, timeout)
            try:
                _safe_extract(archive, Path(tmp) / "x")
            except (tarfile.TarError, OSError) as exc:
                reason = " ".join(str(exc).split())  # tarfile's message spans lines
                raise AssetError(
                    f"{url}: downloaded file is not a valid archive ({reason})"
                ) from exc
            extracted = find_mesh(Path(tmp) / "x", manifest, oid)
            if extracted is None:
                raise AssetError(f"{url}: archive has no {manifest.mesh_path.format(id=oid)}")
            target = dest / oid
            if target.exists():
                shutil.rmtree(target)
            shutil.move(str(Path(tmp) / "x" / oid), str(target))
    return dest
