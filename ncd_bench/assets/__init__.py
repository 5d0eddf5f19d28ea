"""Object assets: the procedural set, YCB and arbitrary mesh imports, and the processing cache.

Every object, whatever its source, goes through the same pipeline (:mod:`.pipeline`): load,
validate units, repair to a watertight volume, move the centre of mass to the origin, decompose
into convex hulls with CoACD, and write the result into a content-addressed cache (:mod:`.cache`).
The scene builder only ever sees :class:`ObjectAsset` records pointing into that cache.

Typical use::

    from ncd_bench.assets import load_object_set, import_ycb
    objects = load_object_set("procedural")            # built-in, offline, cached
    import_ycb(Path("~/data/ycb"), ["025_mug", "011_banana"])
    ycb = load_object_set("ycb")
"""

from __future__ import annotations

from .cache import cache_dir
from .core import PIPELINE_VERSION, DecompositionConfig, ObjectAsset
from .library import available_object_sets, import_meshes, import_ycb, load_object_set
from .procedural import ProceduralObject, procedural_names, procedural_objects
from .ycb import fetch_ycb, load_manifest

__all__ = [
    "DecompositionConfig",
    "ObjectAsset",
    "PIPELINE_VERSION",
    "ProceduralObject",
    "available_object_sets",
    "cache_dir",
    "fetch_ycb",
    "import_meshes",
    "import_ycb",
    "load_manifest",
    "load_object_set",
    "procedural_names",
    "procedural_objects",
]
