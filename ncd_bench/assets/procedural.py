"""The built-in ``procedural`` object set: household-like shapes generated from code.

Why procedural objects: the benchmark must run out of the box, offline, with no licensed data in
the repository. These shapes stand in for the YCB set (same size range, similar masses, the same
kinds of geometric difficulty: flat boxes, round cans, thin walls, handles, long tools, curved and
irregular objects) and are generated on first use, then processed and cached like any other set.

Every shape is:

* **deterministic**: the same ``seed`` gives byte-identical vertex/face arrays (and so the same
  sha256); only the irregular shapes (blobs, fruit skins) use the seed at all, through a per-shape
  ``numpy`` generator seeded with ``(seed, crc32(name))`` so adding a shape never changes another;
* **watertight** with outward normals (built from closed profiles, radial displacements of a
  sphere, or manifold3d booleans, all of which are closed by construction);
* **graspable** by the 85 mm Robotiq 2F-85 (at least one dimension between 2 and 7 cm) and sized
  like its real counterpart, with a per-shape density chosen for a realistic mass (20-600 g);
* **low-poly** (a few hundred to ~2,000 triangles) so CoACD and MuJoCo stay fast.

Units are metres and kilograms; each mesh is centred roughly on its bounding box (the pipeline
moves the centre of mass to the origin later).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

__all__ = ["ProceduralObject", "procedural_objects", "procedural_names", "build_procedural"]

# Rounding of generated vertices [m]. Trigonometric functions may differ in the last bit across
# CPUs/numpy builds; rounding to 0.1 um makes the bytes (and the cache key) stable in practice
# while being far below any physical tolerance.
_DECIMALS = 7


@dataclass(frozen=True)
class ProceduralObject:
    """One generated shape: its mesh, the uniform density that gives its mass, and a description.

    ``mesh.density`` is set to ``density`` as well, so ``mesh.mass`` is the object's mass.
    """

    name: str
    mesh: trimesh.Trimesh
    density: float  # kg/m^3
    description: str

    @property
    def mass(self) -> float:
        """Mass [kg] = density x enclosed volume."""
        return float(self.density * self.mesh.volume)


# --------------------------------------------------------------------------------------------
# Geometry primitives. Written here (rather than trimesh.creation.revolve/sweep_polygon) because
# those need shapely, which is not a dependency, and because building the rings ourselves makes
# watertightness and vertex order (hence determinism) explicit.
# --------------------------------------------------------------------------------------------


def _revolve(profile: np.ndarray, sections: int = 24) -> trimesh.Trimesh:
    """Revolve a closed (r, z) profile about the z axis.

    ``profile`` runs from a point on the axis (r = 0) to another point on the axis; interior
    points must have r > 0. Walking the profile from bottom to top along the outside gives outward
    normals. Each axis point becomes one pole vertex, so the result is closed (watertight).
    """
    profile = np.asarray(profile, dtype=np.float64)
    if profile[0, 0] != 0.0 or profile[-1, 0] != 0.0 or np.any(profile[1:-1, 0] <= 0.0):
        raise ValueError("profile must start and end on the axis and stay off it in between")
    inner = profile[1:-1]
    n_rings = len(inner)
    theta = 2.0 * np.pi * np.arange(sections) / sections
    cos, sin = np.cos(theta), np.sin(theta)
    rings = np.stack(
        [
            inner[:, :1] * cos[None, :],
            inner[:, :1] * sin[None, :],
            np.repeat(inner[:, 1:2], sections, 1),
        ],
        axis=-1,
    ).reshape(-1, 3)
    bottom = len(rings)
    top = bottom + 1
    vertices = np.vstack([rings, [[0.0, 0.0, profile[0, 1]]], [[0.0, 0.0, profile[-1, 1]]]])
    faces: list[np.ndarray] = []
    j = np.arange(sections)
    jn = (j + 1) % sections
    # Bottom fan: pole -> first ring (counter-clockwise seen from below is clockwise from above).
    faces.append(np.stack([np.full(sections, bottom), jn, j], axis=1))
    for i in range(n_rings - 1):
        a, b = i * sections + j, i * sections + jn
        c, d = (i + 1) * sections + j, (i + 1) * sections + jn
        faces.append(np.stack([a, b, d], axis=1))
        faces.append(np.stack([a, d, c], axis=1))
    last = (n_rings - 1) * sections
    faces.append(np.stack([np.full(sections, top), last + j, last + jn], axis=1))
    mesh = trimesh.Trimesh(vertices, np.vstack(faces), process=True)
    return _orient(mesh)


def _parallel_frames(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tangents and two normals along a polyline, by parallel transport (no twisting)."""
    tangent = np.gradient(points, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    seed = np.array([0.0, 0.0, 1.0]) if abs(tangent[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n = np.cross(tangent[0], seed)
    n /= np.linalg.norm(n)
    normals = [n]
    for k in range(1, len(points)):
        n = normals[-1] - tangent[k] * (normals[-1] @ tangent[k])
        normals.append(n / np.linalg.norm(n))
    normal = np.array(normals)
    binormal = np.cross(tangent, normal)
    return tangent, normal, binormal


def _tube(
    points: np.ndarray,
    radii: np.ndarray,
    sections: int = 12,
    scale_nb: tuple[float, float] = (1.0, 1.0),
    cap_length: float | None = None,
) -> trimesh.Trimesh:
    """A closed tube of varying radius swept along a polyline, with pointed/rounded end caps.

    ``scale_nb`` squashes the cross-section into an ellipse (normal, binormal scale). The caps are
    single pole vertices pushed ``cap_length`` beyond the end points along the tangent (default:
    the end radius), which keeps the mesh closed without a separate cap triangulation.
    """
    points = np.asarray(points, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    tangent, normal, binormal = _parallel_frames(points)
    theta = 2.0 * np.pi * np.arange(sections) / sections
    cs = np.cos(theta) * scale_nb[0]
    sn = np.sin(theta) * scale_nb[1]
    rings = (
        points[:, None, :]
        + radii[:, None, None]
        * (cs[None, :, None] * normal[:, None, :] + sn[None, :, None] * binormal[:, None, :])
    ).reshape(-1, 3)
    k = len(points)
    l0 = radii[0] if cap_length is None else cap_length
    l1 = radii[-1] if cap_length is None else cap_length
    start = points[0] - tangent[0] * l0
    end = points[-1] + tangent[-1] * l1
    vertices = np.vstack([rings, start, end])
    s_idx, e_idx = k * sections, k * sections + 1
    j = np.arange(sections)
    jn = (j + 1) % sections
    faces = [np.stack([np.full(sections, s_idx), jn, j], axis=1)]
    for i in range(k - 1):
        a, b = i * sections + j, i * sections + jn
        c, d = (i + 1) * sections + j, (i + 1) * sections + jn
        faces.append(np.stack([a, b, d], axis=1))
        faces.append(np.stack([a, d, c], axis=1))
    last = (k - 1) * sections
    faces.append(np.stack([np.full(sections, e_idx), last + j, last + jn], axis=1))
    mesh = trimesh.Trimesh(vertices, np.vstack(faces), process=True)
    return _orient(mesh)


def _orient(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Make normals point outwards (positive volume); construction order fixes everything else."""
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _box(x: float, y: float, z: float) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(x, y, z))


def _union(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boolean union with manifold3d: exact, watertight and deterministic for the same input."""
    out = trimesh.boolean.union(meshes, engine="manifold")
    return _orient(trimesh.Trimesh(out.vertices, out.faces, process=True))


def _intersection(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    out = trimesh.boolean.intersection(meshes, engine="manifold")
    return _orient(trimesh.Trimesh(out.vertices, out.faces, process=True))


def _smooth_noise(
    directions: np.ndarray, rng: np.random.Generator, terms: int, freq: float
) -> np.ndarray:
    """A smooth random scalar field on the unit sphere: a sum of random plane waves.

    Cheap, deterministic for a seeded ``rng``, and band-limited (so the displaced surface has no
    spikes that would need many convex pieces). Returns values roughly in [-1, 1].
    """
    k = rng.normal(size=(terms, 3)) * freq
    phase = rng.uniform(0.0, 2.0 * np.pi, size=terms)
    amp = rng.uniform(0.5, 1.0, size=terms)
    field = (np.sin(directions @ k.T + phase) * amp).sum(axis=1)
    return field / amp.sum() * 2.0


def _displaced_sphere(
    radii: tuple[float, float, float],
    rng: np.random.Generator,
    amplitude: float,
    freq: float,
    subdivisions: int = 2,
) -> trimesh.Trimesh:
    """An ellipsoid whose surface is pushed in/out along the radius by smooth noise.

    Radial displacement of a star-shaped surface with a factor > 0 can never fold the surface, so
    the result stays watertight and free of self-intersections.
    """
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    d = np.asarray(sphere.vertices)
    factor = 1.0 + amplitude * _smooth_noise(d, rng, terms=6, freq=freq)
    factor = np.clip(factor, 0.5, 1.5)
    vertices = d * factor[:, None] * np.asarray(radii)[None, :]
    return _orient(trimesh.Trimesh(vertices, sphere.faces, process=True))


# --------------------------------------------------------------------------------------------
# The shapes. Each builder takes the per-shape rng and returns (mesh, density [kg/m^3], text).
# Dimensions follow the YCB counterparts (Calli et al. 2015) or common household items.
# --------------------------------------------------------------------------------------------

Builder = Callable[[np.random.Generator], tuple[trimesh.Trimesh, float, str]]


def _box_builder(x: float, y: float, z: float, mass: float, text: str) -> Builder:
    def build(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
        return _box(x, y, z), mass / (x * y * z), text

    return build


def _can(radius: float, height: float, mass: float, text: str, chamfer: float = 0.003) -> Builder:
    """A cylinder with chamfered rims (a rimmed can), convex, 24 sections."""

    def build(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
        h = height / 2.0
        c = chamfer
        profile = [
            (0, -h),
            (radius - c, -h),
            (radius, -h + c),
            (radius, h - c),
            (radius - c, h),
            (0, h),
        ]
        mesh = _revolve(np.array(profile), sections=24)
        return mesh, mass / mesh.volume, text

    return build


def _bottle_water(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    # 0.5 l PET bottle: body r 32 mm, shoulder to a 13 mm neck with a cap; filled (~0.5 kg).
    profile = [
        (0.0, 0.0),
        (0.028, 0.0),
        (0.032, 0.004),
        (0.032, 0.140),
        (0.029, 0.158),
        (0.022, 0.172),
        (0.015, 0.182),
        (0.0135, 0.188),
        (0.0135, 0.200),
        (0.015, 0.201),
        (0.015, 0.214),
        (0.013, 0.216),
        (0.0, 0.216),
    ]
    mesh = _revolve(np.array(profile), sections=20)
    mesh.apply_translation([0, 0, -0.108])
    return mesh, 0.50 / mesh.volume, "0.5 l water bottle (body, shoulder, neck and cap)"


def _bottle_mustard(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    # Squeeze bottle with an oval cross-section (YCB 006 mustard: 95 x 58 x 190 mm, 0.6 kg).
    profile = [
        (0.0, 0.0),
        (0.040, 0.0),
        (0.046, 0.010),
        (0.047, 0.110),
        (0.042, 0.135),
        (0.026, 0.150),
        (0.012, 0.158),
        (0.012, 0.175),
        (0.006, 0.190),
        (0.0, 0.190),
    ]
    mesh = _revolve(np.array(profile), sections=20)
    mesh.apply_scale([1.0, 0.62, 1.0])
    mesh.apply_translation([0, 0, -0.095])
    return mesh, 0.45 / mesh.volume, "oval squeeze bottle with a nozzle (mustard-like)"


def _ball(radius: float, mass: float, text: str) -> Builder:
    def build(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=radius)
        return _orient(mesh), mass / mesh.volume, text

    return build


def _fruit_orange(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    mesh = _displaced_sphere((0.036, 0.036, 0.034), rng, amplitude=0.02, freq=4.0)
    return mesh, 0.14 / mesh.volume, "orange: slightly bumpy sphere, 72 mm"


def _fruit_lemon(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    # Prolate ellipsoid with pointed ends: revolve a profile about the long axis, then lay it down.
    z = np.linspace(-1.0, 1.0, 13)
    r = 0.027 * np.sqrt(np.clip(1.0 - z**2, 0.0, None)) ** 0.8
    profile = np.column_stack([r, z * 0.036])
    profile[0, 0] = profile[-1, 0] = 0.0
    profile[0, 1], profile[-1, 1] = -0.040, 0.040  # the tips
    mesh = _revolve(profile, sections=16)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    return mesh, 0.10 / mesh.volume, "lemon: prolate, pointed ends, 80 x 54 mm"


def _pear(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    # Wide bottom, narrow waist, small top: a concave waist, so CoACD gives several pieces.
    profile = [
        (0.0, 0.0),
        (0.018, 0.002),
        (0.030, 0.012),
        (0.035, 0.028),
        (0.033, 0.045),
        (0.024, 0.062),
        (0.019, 0.075),
        (0.019, 0.088),
        (0.014, 0.100),
        (0.006, 0.106),
        (0.0, 0.107),
    ]
    mesh = _revolve(np.array(profile), sections=18)
    mesh.apply_translation([0, 0, -0.05])
    return mesh, 0.18 / mesh.volume, "pear: bulbous bottom, concave waist"


def _banana(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    # A tube along a circular arc (radius 0.12 m, 85 degrees), thickest in the middle.
    t = np.linspace(0.0, 1.0, 15)
    angle = np.deg2rad(-42.5 + 85.0 * t)
    arc_r = 0.12
    points = np.column_stack(
        [arc_r * np.sin(angle), arc_r * (np.cos(angle) - 1.0), np.zeros_like(t)]
    )
    radii = 0.0055 + 0.0125 * np.sin(np.pi * t) ** 0.6
    mesh = _tube(points, radii, sections=10, scale_nb=(1.0, 0.85), cap_length=0.006)
    return mesh, 0.12 / mesh.volume, "banana: curved tapered tube, 180 mm"


def _bowl(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    # Thin-walled bowl (5 mm wall), 130 mm wide, 55 mm tall: graspable at the rim.
    outer = [
        (0.0, 0.0),
        (0.030, 0.0),
        (0.034, 0.004),
        (0.048, 0.016),
        (0.060, 0.034),
        (0.065, 0.055),
    ]
    inner = [(0.060, 0.055), (0.055, 0.036), (0.044, 0.020), (0.030, 0.009), (0.0, 0.006)]
    mesh = _revolve(np.array(outer + inner), sections=24)
    mesh.apply_translation([0, 0, -0.0275])
    return mesh, 0.15 / mesh.volume, "plastic bowl: revolved wall profile, 130 x 55 mm"


def _mug(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    # Ceramic mug: r 34.5 mm (69 mm fits the 85 mm gripper across), 85 mm tall, 5 mm wall,
    # 8 mm base, and a C-shaped handle (boolean union).
    r, h, wall, base = 0.0345, 0.085, 0.005, 0.008
    body = _revolve(
        np.array(
            [
                (0.0, 0.0),
                (r - 0.002, 0.0),
                (r, 0.002),
                (r, h),
                (r - wall, h),
                (r - wall, base),
                (0.0, base),
            ]
        ),
        sections=24,
    )
    # Handle: a tube along a C-shaped arc in the xz plane whose ends sit inside the wall.
    t = np.linspace(-1.0, 1.0, 11)
    ang = t * np.deg2rad(100.0)
    centre = np.array([r - 0.001, 0.0, 0.045])
    points = centre + np.column_stack([0.024 * np.cos(ang), np.zeros_like(t), 0.028 * np.sin(ang)])
    handle = _tube(
        points, np.full(len(t), 0.0055), sections=8, scale_nb=(1.0, 1.2), cap_length=0.003
    )
    # Clip the handle so nothing of it pokes into the cup cavity.
    keep = _box(0.06, 0.04, 0.12)
    keep.apply_translation([r - wall / 2 + 0.03, 0.0, 0.045])
    mesh = _union([body, _intersection([handle, keep])])
    mesh.apply_translation([-0.01, 0, -h / 2])
    return mesh, 2000.0, "ceramic mug with a handle (boolean union), 69 mm diameter"


def _cup(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    # Tapered plastic tumbler, 52 -> 69 mm, 3 mm wall.
    profile = [
        (0.0, 0.0),
        (0.026, 0.0),
        (0.0345, 0.100),
        (0.0315, 0.100),
        (0.023, 0.004),
        (0.0, 0.004),
    ]
    mesh = _revolve(np.array(profile), sections=24)
    mesh.apply_translation([0, 0, -0.05])
    return mesh, 1050.0, "tapered plastic tumbler, 3 mm wall"


def _tape_roll(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    # A roll of tape: annulus r 48/38 mm, 48 mm wide (hollow through: CoACD splits the ring).
    # An annulus does not touch the axis, so it is not a _revolve profile: use trimesh's
    # primitive (closed and watertight by construction).
    mesh = trimesh.creation.annulus(r_min=0.038, r_max=0.048, height=0.048, sections=24)
    return _orient(mesh), 0.20 / mesh.volume, "roll of tape: hollow ring, 96 mm, 48 mm wide"


def _screwdriver(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    # Handle (r 15 mm, 95 mm) + shaft (r 3 mm, 95 mm) + flat-ish tip, revolved about z.
    profile = [
        (0.0, 0.0),
        (0.010, 0.0),
        (0.015, 0.008),
        (0.015, 0.080),
        (0.010, 0.095),
        (0.004, 0.100),
        (0.003, 0.105),
        (0.003, 0.185),
        (0.0015, 0.195),
        (0.0, 0.196),
    ]
    mesh = _revolve(np.array(profile), sections=12)
    mesh.apply_translation([0, 0, -0.098])
    return mesh, 0.10 / mesh.volume, "screwdriver: thick handle, thin shaft, 196 mm"


def _hammer(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    handle = _box(0.026, 0.018, 0.24)
    head = _box(0.100, 0.024, 0.028)
    head.apply_translation([0.012, 0, 0.12])
    mesh = _union([handle, head])
    return mesh, 0.35 / mesh.volume, "small hammer: box handle + box head (T shape)"


def _spatula(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    t = np.linspace(0.0, 1.0, 6)
    points = np.column_stack([np.zeros_like(t), np.zeros_like(t), -0.10 + 0.17 * t])
    handle = _tube(
        points, np.full(len(t), 0.011), sections=10, scale_nb=(1.0, 0.6), cap_length=0.006
    )
    blade = _box(0.060, 0.004, 0.085)
    blade.apply_translation([0, 0, 0.105])
    mesh = _union([handle, blade])
    return mesh, 0.07 / mesh.volume, "spatula: oval handle + thin flat blade"


def _marker(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    # A thick marker: 21 mm barrel (the 2F-85 needs >= 2 cm to be a fair grasp), tapered tip.
    profile = [
        (0.0, 0.0), (0.0095, 0.0), (0.0105, 0.004), (0.0105, 0.110), (0.006, 0.120),
        (0.0025, 0.125), (0.0, 0.125),
    ]  # fmt: skip
    mesh = _revolve(np.array(profile), sections=12)
    mesh.apply_translation([0, 0, -0.0625])
    return mesh, 0.025 / mesh.volume, "thick marker pen, 21 mm x 125 mm"


def _blob(radii: tuple[float, float, float], mass: float, text: str) -> Builder:
    def build(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
        mesh = _displaced_sphere(radii, rng, amplitude=0.28, freq=2.2)
        return mesh, mass / mesh.volume, text

    return build


def _wrench(rng: np.random.Generator) -> tuple[trimesh.Trimesh, float, str]:
    # Flat bar with a wider ring-shaped end: a ring (annulus) unioned with the bar.
    bar = _box(0.15, 0.014, 0.006)
    ring = trimesh.creation.annulus(r_min=0.007, r_max=0.014, height=0.007, sections=16)
    ring.apply_translation([0.082, 0, 0])
    jaw = _box(0.020, 0.030, 0.007)
    jaw.apply_translation([-0.080, 0, 0])
    mesh = _union([bar, _orient(ring), jaw])
    return mesh, 0.11 / mesh.volume, "wrench: flat bar with a ring end and a jaw end"


_SHAPES: dict[str, Builder] = {
    # Boxes (YCB 003/004/008/009/036/061-like).
    "box_gelatin": _box_builder(0.085, 0.073, 0.028, 0.097, "small flat box (gelatin box)"),
    "box_pudding": _box_builder(0.110, 0.089, 0.035, 0.187, "flat box (pudding box)"),
    "box_sugar": _box_builder(0.089, 0.038, 0.175, 0.514, "tall narrow box (sugar box)"),
    "box_cracker": _box_builder(0.158, 0.060, 0.210, 0.411, "large thin box (cracker box)"),
    "box_small": _box_builder(0.060, 0.045, 0.030, 0.080, "small box (tea box)"),
    "block_wood": _box_builder(0.050, 0.050, 0.100, 0.150, "wooden block 5 x 5 x 10 cm"),
    "foam_brick": _box_builder(0.050, 0.075, 0.050, 0.028, "foam brick (very light)"),
    # Cans.
    "can_soup": _can(0.0335, 0.101, 0.349, "soup can (YCB 005-like)"),
    "can_tuna": _can(0.043, 0.033, 0.171, "tuna can: wide and flat (YCB 007-like)"),
    "can_drink": _can(0.033, 0.122, 0.350, "330 ml drink can"),
    # Bottles.
    "bottle_water": _bottle_water,
    "bottle_mustard": _bottle_mustard,
    # Balls and fruit.
    "ball_tennis": _ball(0.0335, 0.058, "tennis ball"),
    "ball_large": _ball(0.0345, 0.145, "baseball-sized ball, 69 mm"),
    "ball_small": _ball(0.028, 0.041, "racquetball"),
    "fruit_orange": _fruit_orange,
    "fruit_lemon": _fruit_lemon,
    "pear": _pear,
    "banana": _banana,
    # Hollow objects.
    "bowl": _bowl,
    "mug": _mug,
    "cup": _cup,
    "tape_roll": _tape_roll,
    # Tools.
    "screwdriver": _screwdriver,
    "hammer": _hammer,
    "spatula": _spatula,
    "marker": _marker,
    "wrench": _wrench,
    # Irregular blobs (stones, sponges, toys).
    "blob_round": _blob((0.032, 0.028, 0.026), 0.15, "irregular round blob (stone-like)"),
    "blob_flat": _blob((0.045, 0.034, 0.016), 0.10, "irregular flat blob (pebble-like)"),
    "blob_long": _blob((0.060, 0.024, 0.022), 0.12, "irregular elongated blob"),
}


def procedural_names() -> list[str]:
    """Names of the procedural shapes, in a fixed (sorted) order."""
    return sorted(_SHAPES)


def _rng_for(name: str, seed: int) -> np.random.Generator:
    # crc32 is stable across processes and Python versions (unlike hash(), which is salted).
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(name.encode("utf-8"))])


def build_procedural(name: str, seed: int = 0) -> ProceduralObject:
    """Generate one procedural shape. Raises ``KeyError`` for an unknown name."""
    mesh, density, text = _SHAPES[name](_rng_for(name, seed))
    vertices = np.round(np.asarray(mesh.vertices, dtype=np.float64), _DECIMALS) + 0.0  # no -0.0
    faces = np.asarray(mesh.faces, dtype=np.int64)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.density = float(density)
    return ProceduralObject(name=name, mesh=mesh, density=float(density), description=text)


def procedural_objects(seed: int = 0) -> dict[str, ProceduralObject]:
    """Generate the whole built-in set: ``{name: ProceduralObject(mesh, density, ...)}``.

    Deterministic: the same ``seed`` gives byte-identical meshes. Only the irregular shapes depend
    on the seed.
    """
    return {name: build_procedural(name, seed) for name in procedural_names()}
