"""UR10 (CB3) kinematics: the robot constants, forward kinematics and analytic inverse kinematics.

This module is the single source of truth for the arm's geometry, joint limits and link masses;
the MJCF model and the controllers read them from here. It is pure NumPy (plus SciPy's rotation
slerp for Cartesian paths) and does not import MuJoCo, so it can be used in planners and tests
without a simulator.

Frame conventions (standard Denavit-Hartenberg, as published by Universal Robots):

* **Base frame** = DH frame 0. Its origin is at the bottom of the robot's base, z points up along
  the shoulder-pan axis. It is the *controller's* "Base" frame, which is the ROS ``base`` frame of
  ``ur_description``; ROS ``base_link`` is this frame rotated by pi about z (``base_link`` has
  x forward per REP-103, the controller's base has x pointing backwards).
* **Flange frame** = DH frame 6 = ROS ``tool0``. Its origin is the centre of the tool-flange face;
  its **z-axis is the tool axis**, pointing out of the flange (away from the robot). A tool or
  gripper is attached with a fixed transform ``T_flange_tool`` expressed in this frame.
* Joint angles are the controller's joint angles (``q = 0`` is the arm stretched out horizontally
  along base -x), identical to the URDF joint angles of ``ur_description``.

Each link transform is ``T_i = Rz(theta_i) @ Tz(d_i) @ Tx(a_i) @ Rx(alpha_i)`` and the flange pose
is ``T_0_6 = T_1 @ ... @ T_6``. Units are metres, radians, seconds, kilograms, newton-metres.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from ncd_bench.exceptions import UnreachableError

FloatArray = NDArray[np.float64]

_TWO_PI = 2.0 * math.pi

__all__ = [
    "DHParameters",
    "JointLimits",
    "UR10_DH",
    "UR10_HOME_Q",
    "UR10_JOINT_NAMES",
    "UR10_LIMITS",
    "UR10_LINK_MASSES",
    "cartesian_path_ik",
    "forward_kinematics",
    "ik_all",
    "ik_error",
    "interpolate_cartesian",
    "jacobian",
    "solve_ik",
]


# ------------------------------------------------------------------------------------------------
# Robot constants
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DHParameters:
    """Standard Denavit-Hartenberg parameters of a 6-joint arm (one entry per joint).

    Attributes:
        a: Link lengths along the new x-axis [m].
        d: Link offsets along the previous z-axis [m].
        alpha: Link twists about the new x-axis [rad].
    """

    a: tuple[float, float, float, float, float, float]
    d: tuple[float, float, float, float, float, float]
    alpha: tuple[float, float, float, float, float, float]

    def __post_init__(self) -> None:
        for name in ("a", "d", "alpha"):
            values = getattr(self, name)
            if len(values) != 6:
                raise ValueError(f"DHParameters.{name} needs 6 values, got {len(values)}")


#: UR10 (CB3) DH parameters. Source: ur_description ``config/ur10/physical_parameters.yaml``
#: (d1, a2, a3, d4, d5, d6; identical to ``UR10_PARAMS`` in ur_kinematics ``ur_kin.cpp`` and to
#: Universal Robots' published DH table). The yaml does not store alpha; the twists are the
#: standard UR convention, implied by the roll angles in ``default_kinematics.yaml``.
UR10_DH = DHParameters(
    a=(0.0, -0.612, -0.5723, 0.0, 0.0, 0.0),
    d=(0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922),
    alpha=(math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0),
)

#: Joint names, in DH order (the ``ur_description`` names without the ``_joint`` suffix).
UR10_JOINT_NAMES: tuple[str, ...] = (
    "shoulder_pan",
    "shoulder_lift",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
)


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, in DH joint order.

    Attributes:
        lower: Lowest joint position [rad].
        upper: Highest joint position [rad].
        velocity: Largest joint speed [rad/s].
        effort: Largest joint torque [Nm].
    """

    lower: tuple[float, float, float, float, float, float]
    upper: tuple[float, float, float, float, float, float]
    velocity: tuple[float, float, float, float, float, float]
    effort: tuple[float, float, float, float, float, float]

    def __post_init__(self) -> None:
        for name in ("lower", "upper", "velocity", "effort"):
            if len(getattr(self, name)) != 6:
                raise ValueError(f"JointLimits.{name} needs 6 values")
        if any(lo > hi for lo, hi in zip(self.lower, self.upper, strict=True)):
            raise ValueError("JointLimits: every lower limit must be <= its upper limit")

    def contains(self, q: ArrayLike, tol: float = 1e-9) -> bool:
        """Whether joint vector ``q`` (shape (6,)) lies within the position limits (+- ``tol``)."""
        qa = np.asarray(q, dtype=float)
        return bool(
            np.all(qa >= np.asarray(self.lower) - tol)
            and np.all(qa <= np.asarray(self.upper) + tol)
        )


_DEG = math.pi / 180.0

#: UR10 (CB3) joint limits. Source: ur_description ``config/ur10/joint_limits.yaml``, which cites
#: the UR10/CB3 User Manual v3.13 and UR's "Max. joint torques" article. Positions are +-360 deg,
#: except the elbow, which ur_description limits to +-180 deg (the hardware allows +-360, but the
#: shoulder link blocks the elbow beyond about +-pi, and the half range keeps the elbow
#: configuration space connected for planners).
UR10_LIMITS = JointLimits(
    lower=(-_TWO_PI, -_TWO_PI, -math.pi, -_TWO_PI, -_TWO_PI, -_TWO_PI),
    upper=(_TWO_PI, _TWO_PI, math.pi, _TWO_PI, _TWO_PI, _TWO_PI),
    velocity=(120 * _DEG, 120 * _DEG, 180 * _DEG, 180 * _DEG, 180 * _DEG, 180 * _DEG),
    effort=(330.0, 330.0, 150.0, 56.0, 56.0, 56.0),
)

#: UR10 (CB3) link masses [kg]. Source: ur_description ``config/ur10/physical_parameters.yaml``
#: (``inertia_parameters``; the yaml itself flags the base mass as possibly incorrect). Read-only.
UR10_LINK_MASSES: Mapping[str, float] = MappingProxyType(
    {
        "base": 4.0,
        "shoulder": 7.778,
        "upper_arm": 12.93,
        "forearm": 3.87,
        "wrist_1": 1.96,
        "wrist_2": 1.96,
        "wrist_3": 0.202,
    }
)

#: Default IK seed / home pose: upper arm vertical, forearm horizontal, tool pointing straight
#: down (flange z = -base z) with the flange at (-0.688, -0.164, 0.647) in the base frame, i.e. in
#: front of the robot (base -x = ROS base_link +x). This is the customary UR "home" and is far
#: from all three singularities (shoulder, elbow, wrist).
UR10_HOME_Q: tuple[float, ...] = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)


# ------------------------------------------------------------------------------------------------
# Small SE(3) helpers
# ------------------------------------------------------------------------------------------------


def _dh_transforms(q: FloatArray, dh: DHParameters) -> FloatArray:
    """Link transforms ``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` for joints ``(..., 6)``.

    Returns an array of shape ``(..., 6, 4, 4)``.
    """
    ct, st = np.cos(q), np.sin(q)
    a = np.asarray(dh.a)
    d = np.asarray(dh.d)
    ca, sa = np.cos(dh.alpha), np.sin(dh.alpha)
    T = np.zeros(q.shape + (4, 4))
    T[..., 0, 0] = ct
    T[..., 0, 1] = -st * ca
    T[..., 0, 2] = st * sa
    T[..., 0, 3] = a * ct
    T[..., 1, 0] = st
    T[..., 1, 1] = ct * ca
    T[..., 1, 2] = -ct * sa
    T[..., 1, 3] = a * st
    T[..., 2, 1] = sa
    T[..., 2, 2] = ca
    T[..., 2, 3] = d
    T[..., 3, 3] = 1.0
    return T


def _dh_single_inv(theta: float, d: float, a: float, alpha: float) -> FloatArray:
    """Inverse of :func:`_dh_single`, written out: ``R^T`` and ``-R^T p = (-a, -sa d, -ca d)``.

    Cheaper than a general rigid inverse, and the IK needs three of them per branch.
    """
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, st, 0.0, -a],
            [-st * ca, ct * ca, sa, -sa * d],
            [st * sa, -ct * sa, ca, -ca * d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _inv_se3(T: FloatArray) -> FloatArray:
    """Inverse of rigid transform(s) ``(..., 4, 4)``, using R^T instead of a general inverse."""
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def _frames(q: FloatArray, dh: DHParameters) -> FloatArray:
    """Cumulative frames ``T_0_i`` for i = 0..6, shape ``(..., 7, 4, 4)`` (index 0 = identity)."""
    links = _dh_transforms(q, dh)
    out = np.empty(q.shape[:-1] + (7, 4, 4))
    out[..., 0, :, :] = np.eye(4)
    for i in range(6):
        out[..., i + 1, :, :] = out[..., i, :, :] @ links[..., i, :, :]
    return out


def _as_joints(q: ArrayLike) -> FloatArray:
    """Validate a joint vector ``(6,)`` or batch ``(M, 6)``; returns a float array."""
    qa = np.asarray(q, dtype=float)
    if qa.ndim not in (1, 2) or qa.shape[-1] != 6:
        raise ValueError(f"joint angles must have shape (6,) or (M, 6), got {qa.shape}")
    if not np.all(np.isfinite(qa)):
        raise ValueError("joint angles must be finite")
    return qa


def _as_transform(T: ArrayLike, name: str) -> FloatArray:
    """Validate a single homogeneous rigid transform (4x4, orthonormal rotation, det +1)."""
    Ta = np.asarray(T, dtype=float)
    if Ta.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 homogeneous transform, got shape {Ta.shape}")
    if not np.all(np.isfinite(Ta)):
        raise ValueError(f"{name} must be finite")
    R = Ta[:3, :3]
    # A loose tolerance: poses built from float32 sources or composed many times drift a little,
    # but anything beyond 1e-6 is a caller bug (e.g. a scaled or sheared matrix), not noise.
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0.0:
        raise ValueError(f"{name} rotation part is not a proper rotation matrix")
    if np.abs(Ta[3] - (0.0, 0.0, 0.0, 1.0)).max() > 1e-9:
        raise ValueError(f"{name} last row must be [0, 0, 0, 1]")
    return Ta


def _rotation_angle(R: FloatArray) -> FloatArray:
    """Rotation angle(s) in [0, pi] of rotation matrices ``(..., 3, 3)``.

    Uses atan2(sin, cos) rather than arccos((tr - 1) / 2): arccos loses half the digits near 0,
    which would make 1e-9 rad residuals unmeasurable.
    """
    cos = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    v = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    sin = 0.5 * np.linalg.norm(v, axis=-1)
    return np.arctan2(sin, cos)


def _pose_error(T_actual: FloatArray, T_target: FloatArray) -> FloatArray:
    """6-vector error ``[p_target - p, omega]`` (base frame), ``exp([omega]) R = R_target``.

    Shapes ``(..., 4, 4)`` -> ``(..., 6)``. The rotation part is the exact log map except within
    ~1e-6 rad of pi (never the case when refining an analytic solution, whose error is tiny).
    """
    dp = T_target[..., :3, 3] - T_actual[..., :3, 3]
    R_err = T_target[..., :3, :3] @ np.swapaxes(T_actual[..., :3, :3], -1, -2)
    v = 0.5 * np.stack(
        [
            R_err[..., 2, 1] - R_err[..., 1, 2],
            R_err[..., 0, 2] - R_err[..., 2, 0],
            R_err[..., 1, 0] - R_err[..., 0, 1],
        ],
        axis=-1,
    )
    sin = np.linalg.norm(v, axis=-1)
    angle = _rotation_angle(R_err)
    # omega = angle * axis = v * angle / sin(angle); the ratio tends to 1 for small angles.
    scale = np.where(sin > 1e-12, angle / np.maximum(sin, 1e-300), 1.0)
    return np.concatenate([dp, v * scale[..., None]], axis=-1)


# ------------------------------------------------------------------------------------------------
# Forward kinematics and Jacobian
# ------------------------------------------------------------------------------------------------


def forward_kinematics(
    q: ArrayLike,
    dh: DHParameters = UR10_DH,
    T_flange_tool: ArrayLike | None = None,
) -> FloatArray:
    """Pose of the flange (DH frame 6), or of a tool fixed to it, in the base frame.

    Args:
        q: Joint angles, shape ``(6,)`` or a batch ``(M, 6)`` [rad].
        dh: DH parameters of the arm.
        T_flange_tool: Optional fixed 4x4 transform of the tool frame in the flange frame; the
            result is then ``T_base_flange @ T_flange_tool``.

    Returns:
        ``(4, 4)`` homogeneous transform, or ``(M, 4, 4)`` for a batch.
    """
    qa = _as_joints(q)
    links = _dh_transforms(qa, dh)
    T = links[..., 0, :, :]
    for i in range(1, 6):
        T = T @ links[..., i, :, :]
    if T_flange_tool is not None:
        T = T @ _as_transform(T_flange_tool, "T_flange_tool")
    return T


def jacobian(
    q: ArrayLike,
    dh: DHParameters = UR10_DH,
    T_flange_tool: ArrayLike | None = None,
) -> FloatArray:
    """Geometric Jacobian in the base frame, rows ``[v; omega]``.

    ``v`` is the linear velocity of the flange origin (or of the tool origin if
    ``T_flange_tool`` is given) and ``omega`` the angular velocity, both in base coordinates:
    ``[v; omega] = J @ qdot``. Column i is ``[z_{i-1} x (p - o_{i-1}); z_{i-1}]``.

    Args:
        q: Joint angles ``(6,)`` or ``(M, 6)``.
        dh: DH parameters.
        T_flange_tool: Optional fixed tool transform in the flange frame.

    Returns:
        ``(6, 6)`` or ``(M, 6, 6)``.
    """
    qa = _as_joints(q)
    F = _frames(qa, dh)
    p = F[..., 6, :3, 3]
    if T_flange_tool is not None:
        p = (F[..., 6, :, :] @ _as_transform(T_flange_tool, "T_flange_tool"))[..., :3, 3]
    z = F[..., :6, :3, 2]  # joint i rotates about z of frame i-1
    o = F[..., :6, :3, 3]
    Jv = np.cross(z, p[..., None, :] - o)
    J = np.concatenate([Jv, z], axis=-1)  # (..., 6 joints, 6 rows)
    return np.swapaxes(J, -1, -2)


def ik_error(
    q: ArrayLike,
    T_base_tool: ArrayLike,
    dh: DHParameters = UR10_DH,
    T_flange_tool: ArrayLike | None = None,
) -> tuple[float, float]:
    """Position error [m] and orientation error [rad, in 0..pi] of ``FK(q)`` against a pose."""
    T_act = forward_kinematics(q, dh, T_flange_tool)
    T_tgt = np.asarray(T_base_tool, dtype=float)
    if T_act.shape != (4, 4) or T_tgt.shape != (4, 4):
        raise ValueError("ik_error takes one joint vector (6,) and one 4x4 pose")
    pos = float(np.linalg.norm(T_tgt[:3, 3] - T_act[:3, 3]))
    rot = float(_rotation_angle(T_tgt[:3, :3].T @ T_act[:3, :3]))
    return pos, rot


# ------------------------------------------------------------------------------------------------
# Analytic inverse kinematics
# ------------------------------------------------------------------------------------------------
#
# Derivation (ours, from the DH table; it holds for every arm with the UR structure:
# a1 = a4 = a5 = a6 = 0, d2 = d3 = 0, alpha = (pi/2, 0, 0, pi/2, -pi/2, 0)):
#
# Joints 2, 3, 4 have parallel axes, all along z1 = (sin q1, -cos q1, 0). Every point from frame
# 1 to the origin of frame 5 therefore moves in planes normal to z1, and the origin o5 (the
# "wrist centre" o6 - d6 z6) sits at height d4 above the plane through the base axis:
#     o5 . z1 = d4   ->   r sin(q1 - phi) = d4,  phi = atan2(o5_y, o5_x), r = |o5_xy|
#     q1 = phi + asin(d4 / r)   or   phi + pi - asin(d4 / r)          (shoulder left / right)
# which needs r >= d4.
#
# z6 = z5, and expressed in frame 4, z5 = (-sin q5, cos q5, 0) while z3 (= z1) = (0, 1, 0), so
# z6 . z1 = cos q5 (equivalently cos q5 = (o6 . z1 - d4) / d6, the textbook form). Carrying on
# to frame 6, z1 = (sin q5 cos q6, -sin q5 sin q6, cos q5) there, so with w = R_0_6^T z1:
#     q5 = +-atan2(hypot(w_x, w_y), w_z)                               (wrist flip)
#     q6 = atan2(-w_y / sin q5, w_x / sin q5)
# atan2 of the measured sine and cosine, rather than acos(cos q5), matters at the wrist
# singularity: acos turns a 1e-16 rounding error of the cosine into a 1.5e-8 rad angle, which
# would pass for a regular wrist and make q6 the angle of pure rounding noise.
# At sin q5 = 0 (wrist singularity: the wrist_3 axis is parallel to axes 2, 3, 4) the solutions
# form a one-parameter family: q6 is free, and o4 = o5 - d5 z4 then moves on a circle around o5
# with q2, q3, q4 following. We take q6 from a caller-provided hint (solve_ik: the seed's q6, so
# the wrist does not spin) and solve q2..q4 for it; if the elbow cannot reach with that q6, the
# nearest q6 that it can reach with is used instead (_singular_wrist_q6).
#
# With q1, q5, q6 known, T_1_4 = A1^-1 T_0_6 A6^-1 A5^-1 = A2 A3 A4 is a planar 2-link arm
# (a2, a3) whose end o4 has in-plane coordinates (x, y) = T_1_4[:2, 3]:
#     cos q3 = (x^2 + y^2 - a2^2 - a3^2) / (2 a2 a3),  q3 = +-acos(...)  (elbow up / down)
#     q2 = atan2(y, x) - atan2(a3 sin q3, a2 + a3 cos q3)
# and R_1_4 = Rz(q2 + q3 + q4) Rx(pi/2), so q2 + q3 + q4 = atan2(R_1_4[1, 0], R_1_4[0, 0]).
#
# 2 x 2 x 2 = 8 solutions, each then polished by damped Newton steps and verified by FK.

#: |sin q5| below this counts as the wrist singularity (q6 then comes from the hint).
_WRIST_SINGULAR_EPS = 1e-9
#: How far past +-1 cos q3 may be before the branch is declared unreachable. Near-singular poses
#: (elbow almost straight *and* wrist almost singular) amplify rounding to ~1e-8 here; the
#: clipped branch is then at most ~3e-7 m off and the FK verification has the final word.
_COS_SLACK = 1e-6
#: At the wrist singularity, keep the elbow at least this far from straight/folded [rad] when
#: the q6 hint has to be changed (a straight elbow is itself a singularity).
_ELBOW_MARGIN = 0.05
#: Damping of the Newton polish; small so that it converges quadratically away from singularities
#: yet stays bounded at them.
_DLS_DAMPING = 1e-6


#: The link twists of every UR arm (CB3 and e-Series alike).
_UR_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


def _check_ur_structure(dh: DHParameters) -> None:
    """Raise ValueError unless ``dh`` has the UR geometry the closed form relies on."""
    ok = (
        all(abs(dh.a[i]) < 1e-12 for i in (0, 3, 4, 5))
        and all(abs(dh.d[i]) < 1e-12 for i in (1, 2))
        and all(abs(x - y) < 1e-9 for x, y in zip(dh.alpha, _UR_ALPHA, strict=True))
        and abs(dh.a[1]) > 0
        and abs(dh.a[2]) > 0
        and abs(dh.d[5]) > 0
    )
    if not ok:
        raise ValueError(
            "the analytic IK needs the UR geometry: a1=a4=a5=a6=0, d2=d3=0, d6!=0, "
            "alpha=(pi/2, 0, 0, pi/2, -pi/2, 0)"
        )


def _wrap_pi(q: FloatArray) -> FloatArray:
    """Wrap angles to [-pi, pi)."""
    return (q + math.pi) % _TWO_PI - math.pi


@dataclass
class _IkDiagnostics:
    """Why the analytic IK produced few or no solutions (feeds the UnreachableError message)."""

    shoulder_reach: bool = True  # some shoulder branch exists (r >= d4)
    r: float = 0.0
    elbow_reach: bool = False  # some elbow triangle closes (|cos q3| <= 1)
    worst_plane_dist: float = 0.0  # in-plane distance of the closest failing branch
    n_analytic: int = 0  # candidates produced by the closed form
    n_rejected_residual: int = 0  # candidates dropped by the FK verification
    max_residual: tuple[float, float] = (0.0, 0.0)


def _singular_wrist_q6(T16: FloatArray, q6_hint: float, dh: DHParameters) -> float:
    """The q6 nearest ``q6_hint`` for which the elbow triangle closes, at the wrist singularity.

    With sin q5 = 0 the point o4 solved for lies at ``P(q6) = C + d5 (u sin q6 + v cos q6)`` in
    the arm plane (C = in-plane part of o6 - d6 z6, u, v = first two columns of R_1_6), so
    ``|P|^2 = |C|^2 + d5^2 + 2 d5 rho cos(q6 - psi)``. The elbow needs
    ``|P|^2 = a2^2 + a3^2 + 2 a2 a3 cos q3``; this gives the admissible interval of
    ``cos(q6 - psi)``. The hint is kept whenever it is admissible, so a seed's wrist is not spun
    needlessly; otherwise the nearest angle that keeps the elbow ``_ELBOW_MARGIN`` off straight
    (or, if that is impossible, the nearest admissible angle).
    """
    a2, a3, d5, d6 = dh.a[1], dh.a[2], dh.d[4], dh.d[5]
    C = T16[:2, 3] - d6 * T16[:2, 2]
    u, v = T16[:2, 0], T16[:2, 1]
    cu, cv = float(C @ u), float(C @ v)
    rho = math.hypot(cu, cv)
    if rho < 1e-12:
        return q6_hint  # every q6 gives the same |P|: the hint is as good as any
    psi = math.atan2(cu, cv)
    base = float(C @ C) + d5 * d5
    t_hint = math.remainder(q6_hint - psi, _TWO_PI)

    def admissible(c3_lim: float) -> tuple[float, float] | None:
        """Interval of |t| = |q6 - psi| for which |cos q3| <= c3_lim, or None if empty."""
        p2_lo = a2 * a2 + a3 * a3 - 2.0 * abs(a2 * a3) * c3_lim
        p2_hi = a2 * a2 + a3 * a3 + 2.0 * abs(a2 * a3) * c3_lim
        lo = (p2_lo - base) / (2.0 * d5 * rho)
        hi = (p2_hi - base) / (2.0 * d5 * rho)
        if lo > 1.0 or hi < -1.0:
            return None
        # cos t in [lo, hi]  <=>  |t| in [acos(hi), acos(lo)]
        return math.acos(min(hi, 1.0)), math.acos(max(lo, -1.0))

    exact = admissible(1.0 + _COS_SLACK)
    if exact is None:
        return q6_hint  # unreachable for every q6; the caller's elbow check reports it
    if exact[0] <= abs(t_hint) <= exact[1]:
        return q6_hint  # the hint works: keep the caller's wrist angle
    # Otherwise move q6 as little as possible, preferably to where the elbow is not straight.
    # (Target the exact bound 1.0 rather than 1.0 + slack, so that rounding cannot push the
    # chosen q6 just outside the interval the elbow check accepts.)
    t_min, t_max = admissible(math.cos(_ELBOW_MARGIN)) or admissible(1.0) or exact
    ends = (t_min, t_max, -t_min, -t_max)
    best = min(ends, key=lambda t: abs(math.remainder(t - t_hint, _TWO_PI)))
    return q6_hint + math.remainder(best - t_hint, _TWO_PI)


def _analytic_candidates(
    T06: FloatArray, dh: DHParameters, q6_hint: float, diag: _IkDiagnostics
) -> FloatArray:
    """Closed-form solutions (not yet polished or verified) for a flange pose; shape (K, 6)."""
    a2, a3 = dh.a[1], dh.a[2]
    d1, d4, d5, d6 = dh.d[0], dh.d[3], dh.d[4], dh.d[5]
    alpha = dh.alpha
    p06 = T06[:3, 3]
    z6 = T06[:3, 2]
    p05 = p06 - d6 * z6

    r = math.hypot(p05[0], p05[1])
    diag.r = r
    if r < abs(d4) * (1.0 - 1e-12):
        # The wrist centre is inside the cylinder of radius d4 around the base axis: the
        # shoulder offset makes that region unreachable for every branch.
        diag.shoulder_reach = False
        return np.zeros((0, 6))
    phi = math.atan2(p05[1], p05[0])
    beta = math.asin(max(-1.0, min(1.0, d4 / r)))
    q1_options = (phi + beta, phi + math.pi - beta)

    sols: list[tuple[float, float, float, float, float, float]] = []
    R06 = T06[:3, :3]
    for q1 in q1_options:
        s1, c1 = math.sin(q1), math.cos(q1)
        # w = R06^T z1, with z1 = (s1, -c1, 0): z1 expressed in the flange frame.
        w_x = R06[0, 0] * s1 - R06[1, 0] * c1
        w_y = R06[0, 1] * s1 - R06[1, 1] * c1
        w_z = R06[0, 2] * s1 - R06[1, 2] * c1
        s5_abs = math.hypot(w_x, w_y)
        q5_abs = math.atan2(s5_abs, w_z)
        A1_inv = _dh_single_inv(q1, d1, 0.0, alpha[0])
        T16 = A1_inv @ T06
        for sign in (1.0, -1.0):
            q5 = sign * q5_abs
            if s5_abs < _WRIST_SINGULAR_EPS:
                q6 = _singular_wrist_q6(T16, q6_hint, dh)
            else:
                s5 = sign * s5_abs
                q6 = math.atan2(-w_y / s5, w_x / s5)
            A5_inv = _dh_single_inv(q5, d5, 0.0, alpha[4])
            A6_inv = _dh_single_inv(q6, d6, 0.0, alpha[5])
            T14 = T16 @ A6_inv @ A5_inv
            x, y = T14[0, 3], T14[1, 3]
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            if abs(c3) > 1.0 + _COS_SLACK:
                # Elbow triangle does not close: the wrist is too far from (or too close to)
                # the shoulder on this branch.
                dist = math.hypot(x, y)
                if not diag.elbow_reach:
                    diag.worst_plane_dist = dist
                continue
            diag.elbow_reach = True
            q3_abs = math.acos(max(-1.0, min(1.0, c3)))
            q234 = math.atan2(T14[1, 0], T14[0, 0])
            for q3 in (q3_abs, -q3_abs):
                q2 = math.atan2(y, x) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
                q4 = q234 - q2 - q3
                sols.append((q1, q2, q3, q4, q5, q6))
    out = _wrap_pi(np.array(sols, dtype=float).reshape(-1, 6))
    diag.n_analytic = len(out)
    return out


def _polish(
    q: FloatArray, T06: FloatArray, dh: DHParameters, steps: int
) -> tuple[FloatArray, FloatArray]:
    """Damped Newton steps on a batch of solutions ``(K, 6)`` towards flange pose ``T06``.

    The closed form is already accurate to ~1e-12 in the generic case; the polish removes the
    error that rounding amplifies near singular branches (e.g. sin q5 ~ 1e-8). Returns the
    polished joints and their final 6-vector errors ``(K, 6)``.
    """
    q = q.copy()
    F = _frames(q, dh)
    err = _pose_error(F[:, 6], T06)
    for _ in range(steps):
        active = np.linalg.norm(err, axis=-1) > 1e-13
        if not np.any(active):
            break
        J = jacobian(q[active], dh)
        JJt = J @ np.swapaxes(J, -1, -2) + (_DLS_DAMPING**2) * np.eye(6)
        y = np.linalg.solve(JJt, err[active][..., None])[..., 0]
        q[active] += np.einsum("kji,kj->ki", J, y)  # dq = J^T (J J^T + l^2 I)^-1 e
        F = _frames(q, dh)
        err = _pose_error(F[:, 6], T06)
    return q, err


def _flange_target(T_base_tool: ArrayLike, T_flange_tool: ArrayLike | None) -> FloatArray:
    """Flange pose for a tool pose: ``T_base_flange = T_base_tool @ inv(T_flange_tool)``."""
    T = _as_transform(T_base_tool, "T_base_tool")
    if T_flange_tool is not None:
        T = T @ _inv_se3(_as_transform(T_flange_tool, "T_flange_tool"))
    return T


def _ik_all_diag(
    T_base_tool: ArrayLike,
    dh: DHParameters,
    T_flange_tool: ArrayLike | None,
    pos_tol: float,
    rot_tol: float,
    q6_hint: float,
    refine_steps: int,
) -> tuple[FloatArray, _IkDiagnostics]:
    """:func:`ik_all` plus the diagnostics that :func:`solve_ik` turns into an error message."""
    _check_ur_structure(dh)
    T06 = _flange_target(T_base_tool, T_flange_tool)
    diag = _IkDiagnostics()
    cand = _analytic_candidates(T06, dh, q6_hint, diag)
    if len(cand) == 0:
        return cand, diag
    q, err = _polish(cand, T06, dh, refine_steps)
    if T_flange_tool is None:
        pos_err = np.linalg.norm(err[:, :3], axis=-1)
        rot_err = np.linalg.norm(err[:, 3:], axis=-1)
    else:
        # Verify at the tool point, not the flange: an orientation residual moves a tool point
        # at distance L by L * angle, which the flange residual alone would not show.
        T_tool = _as_transform(T_base_tool, "T_base_tool")
        T_act = forward_kinematics(q, dh, T_flange_tool)
        pos_err = np.linalg.norm(T_act[:, :3, 3] - T_tool[:3, 3], axis=-1)
        rot_err = _rotation_angle(np.swapaxes(T_act[:, :3, :3], -1, -2) @ T_tool[:3, :3])
    good = (pos_err <= pos_tol) & (rot_err <= rot_tol)
    diag.n_rejected_residual = int(np.count_nonzero(~good))
    diag.max_residual = (float(pos_err.max()), float(rot_err.max()))
    q = _wrap_pi(q[good])
    # Singular poses make branches coincide (e.g. q5 = +-0); report each distinct solution once:
    # keep solution i unless it equals (mod 2 pi) an earlier one.
    same = np.abs(_wrap_pi(q[:, None, :] - q[None, :, :])).max(axis=-1) <= 1e-7
    duplicate = np.tril(same, k=-1).any(axis=1)
    return q[~duplicate], diag


def ik_all(
    T_base_tool: ArrayLike,
    dh: DHParameters = UR10_DH,
    T_flange_tool: ArrayLike | None = None,
    *,
    pos_tol: float = 1e-6,
    rot_tol: float = 1e-6,
    q6_hint: float = 0.0,
    refine_steps: int = 3,
) -> FloatArray:
    """All analytic IK solutions of a UR-type arm for a tool pose, wrapped to [-pi, pi).

    Up to 8 solutions (shoulder left/right x wrist flip x elbow up/down), in that nesting order.
    Each is polished by up to ``refine_steps`` damped Newton steps and verified by forward
    kinematics; solutions whose residual exceeds ``pos_tol`` [m] or ``rot_tol`` [rad] are dropped
    and coincident ones (at singularities) reported once. Joint limits are NOT applied here (see
    :func:`solve_ik`).

    Args:
        T_base_tool: Target 4x4 pose of the tool (the flange if ``T_flange_tool`` is None) in the
            base frame.
        dh: DH parameters with the UR structure (ValueError otherwise).
        T_flange_tool: Optional fixed tool transform in the flange frame.
        pos_tol: Largest accepted position residual [m].
        rot_tol: Largest accepted orientation residual [rad].
        q6_hint: Wrist-3 angle used at the wrist singularity (sin q5 = 0), where the solutions
            form a one-parameter family in q6. It is kept if the elbow can reach with it,
            otherwise the nearest q6 that keeps the elbow off straight is used.
        refine_steps: Number of Newton polish steps (at most; stops early when converged).

    Returns:
        ``(K, 6)`` array, ``0 <= K <= 8``. ``K == 0`` means the pose is unreachable.
    """
    q, _ = _ik_all_diag(T_base_tool, dh, T_flange_tool, pos_tol, rot_tol, q6_hint, refine_steps)
    return q


def _default_weights(limits: JointLimits) -> FloatArray:
    """Per-joint weights 1 / v_max, normalised to max 1: the distance then approximates motion
    time, so the slow, heavy shoulder joints count more than the fast wrist joints."""
    w = 1.0 / np.asarray(limits.velocity, dtype=float)
    return w / w.max()


def _fit_to_limits(
    sols: FloatArray, seed: FloatArray, limits: JointLimits
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Move each joint of each solution by a multiple of 2 pi into the limits, as near the seed
    as possible. Returns ``(K, 6)`` joints and a ``(K,)`` mask of solutions that fit.

    The weighted distance is a sum over joints, so choosing each joint's 2 pi-equivalent
    independently is optimal.
    """
    lo = np.asarray(limits.lower, dtype=float)
    hi = np.asarray(limits.upper, dtype=float)
    tol = 1e-9  # a solution exactly on a limit (e.g. elbow = pi) must not be lost to rounding
    k_min = np.ceil((lo - tol - sols) / _TWO_PI)
    k_max = np.floor((hi + tol - sols) / _TWO_PI)
    k = np.clip(np.round((seed - sols) / _TWO_PI), k_min, k_max)
    fitted = np.clip(sols + k * _TWO_PI, lo, hi)
    ok = np.all(k_min <= k_max, axis=-1)
    return fitted, ok


def solve_ik(
    T_base_tool: ArrayLike,
    q_seed: ArrayLike | None = None,
    limits: JointLimits = UR10_LIMITS,
    T_flange_tool: ArrayLike | None = None,
    pos_tol: float = 1e-4,
    rot_tol: float = 1e-3,
    *,
    dh: DHParameters = UR10_DH,
    weights: ArrayLike | None = None,
) -> FloatArray:
    """The IK solution within the joint limits that is closest to a seed.

    All analytic solutions (:func:`ik_all`) are considered, each joint shifted by multiples of
    2 pi wherever its range allows (so a +-2 pi joint has two candidates); the one minimising the
    weighted distance ``|| weights * (q - q_seed) ||`` wins.

    Args:
        T_base_tool: Target 4x4 tool pose in the base frame.
        q_seed: Seed / current joints ``(6,)``; default :data:`UR10_HOME_Q`.
        limits: Joint position limits to respect.
        T_flange_tool: Optional fixed tool transform in the flange frame.
        pos_tol: Largest accepted position error [m].
        rot_tol: Largest accepted orientation error [rad].
        dh: DH parameters (UR structure).
        weights: Per-joint distance weights ``(6,)``; default ``1 / v_max`` normalised, i.e. a
            proxy for motion time.

    Returns:
        Joint angles ``(6,)`` within ``limits``.

    Raises:
        UnreachableError: The pose is out of reach, every solution violates the joint limits, or
            the pose is singular and no solution meets the tolerances. Never returns an
            approximate answer.
        ValueError: Malformed inputs (not a rigid transform, wrong shapes).
    """
    seed = np.asarray(UR10_HOME_Q if q_seed is None else q_seed, dtype=float)
    if seed.shape != (6,) or not np.all(np.isfinite(seed)):
        raise ValueError(f"q_seed must be 6 finite joint angles, got shape {seed.shape}")
    w = _default_weights(limits) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (6,) or np.any(w < 0):
        raise ValueError("weights must be 6 non-negative numbers")

    sols, diag = _ik_all_diag(
        T_base_tool, dh, T_flange_tool, pos_tol, rot_tol, q6_hint=float(seed[5]), refine_steps=3
    )
    if len(sols) == 0:
        raise UnreachableError(_unreachable_message(diag, dh, T_base_tool))

    fitted, ok = _fit_to_limits(sols, seed, limits)
    if not np.any(ok):
        raise UnreachableError(
            f"outside joint limits: all {len(sols)} IK solutions of the pose violate the joint "
            f"limits (e.g. {np.round(sols[0], 3).tolist()} rad; limits lower="
            f"{np.round(limits.lower, 3).tolist()}, upper={np.round(limits.upper, 3).tolist()})"
        )
    fitted = fitted[ok]
    dist = np.linalg.norm(w * (fitted - seed), axis=-1)
    return fitted[int(np.argmin(dist))].copy()


def _unreachable_message(diag: _IkDiagnostics, dh: DHParameters, T_base_tool: ArrayLike) -> str:
    """Human-readable reason for an IK failure."""
    p = np.round(np.asarray(T_base_tool, dtype=float)[:3, 3], 4).tolist()
    if not diag.shoulder_reach:
        return (
            f"out of reach: target {p} puts the wrist centre {diag.r:.4f} m from the base axis, "
            f"inside the shoulder-offset cylinder (radius d4 = {dh.d[3]:.4f} m)"
        )
    if not diag.elbow_reach:
        reach_max = abs(dh.a[1]) + abs(dh.a[2])
        reach_min = abs(abs(dh.a[1]) - abs(dh.a[2]))
        return (
            f"out of reach: target {p} puts the wrist {diag.worst_plane_dist:.4f} m from the "
            f"shoulder axis in the arm plane; the upper arm + forearm reach "
            f"{reach_min:.4f}..{reach_max:.4f} m"
        )
    return (
        f"singular: target {p} is at or too near a kinematic singularity; none of the "
        f"{diag.n_analytic} analytic solutions met the tolerances after refinement (largest "
        f"residual {diag.max_residual[0]:.2e} m / {diag.max_residual[1]:.2e} rad)"
    )


# ------------------------------------------------------------------------------------------------
# Cartesian paths
# ------------------------------------------------------------------------------------------------


def interpolate_cartesian(T_start: ArrayLike, T_goal: ArrayLike, n: int) -> FloatArray:
    """``n`` SE(3) waypoints from ``T_start`` to ``T_goal`` (both included).

    Position is interpolated linearly (a straight line), orientation by slerp (constant angular
    velocity about a fixed axis), both with the same parameter, so the tool moves along a
    straight line while turning uniformly.

    Returns:
        ``(n, 4, 4)``.
    """
    if n < 2:
        raise ValueError(f"n must be >= 2 (start and goal), got {n}")
    T0 = _as_transform(T_start, "T_start")
    T1 = _as_transform(T_goal, "T_goal")
    s = np.linspace(0.0, 1.0, n)
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]])))
    out = np.zeros((n, 4, 4))
    out[:, :3, :3] = slerp(s).as_matrix()
    out[:, :3, 3] = (1.0 - s)[:, None] * T0[:3, 3] + s[:, None] * T1[:3, 3]
    out[:, 3, 3] = 1.0
    # Keep the exact endpoints (slerp round-trips through quaternions, which costs ~1e-16).
    out[0], out[-1] = T0, T1
    return out


def cartesian_path_ik(
    waypoints: ArrayLike | Sequence[ArrayLike],
    q_start: ArrayLike,
    limits: JointLimits = UR10_LIMITS,
    T_flange_tool: ArrayLike | None = None,
    max_joint_step: float = 0.3,
    pos_tol: float = 1e-4,
    rot_tol: float = 1e-3,
    *,
    dh: DHParameters = UR10_DH,
    weights: ArrayLike | None = None,
) -> FloatArray:
    """Joint waypoints that follow a sequence of tool poses, each seeded with the previous one.

    Args:
        waypoints: ``(n, 4, 4)`` tool poses (e.g. from :func:`interpolate_cartesian`).
        q_start: Current joints ``(6,)``; the first waypoint is solved from it.
        limits: Joint limits.
        T_flange_tool: Optional fixed tool transform in the flange frame.
        max_joint_step: Largest allowed change of any joint between consecutive waypoints
            (including from ``q_start`` to the first) [rad]. A larger jump means the nearest IK
            solution lies on another branch (shoulder/elbow/wrist flip, typically when the path
            crosses a singularity), and interpolating joints between such waypoints would leave
            the Cartesian line.
        pos_tol: Position tolerance per waypoint [m].
        rot_tol: Orientation tolerance per waypoint [rad].
        dh: DH parameters.
        weights: Per-joint distance weights passed to :func:`solve_ik`.

    Returns:
        ``(n, 6)`` joint waypoints.

    Raises:
        UnreachableError: A waypoint has no solution, or a step exceeds ``max_joint_step``.
    """
    poses = np.asarray(waypoints, dtype=float)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"waypoints must have shape (n, 4, 4), got {poses.shape}")
    q_prev = np.asarray(q_start, dtype=float)
    if q_prev.shape != (6,):
        raise ValueError("q_start must have shape (6,)")
    out = np.empty((len(poses), 6))
    for i, T in enumerate(poses):
        try:
            q = solve_ik(T, q_prev, limits, T_flange_tool, pos_tol, rot_tol, dh=dh, weights=weights)
        except UnreachableError as exc:
            raise UnreachableError(f"Cartesian path waypoint {i}/{len(poses)}: {exc}") from exc
        step = np.abs(q - q_prev)
        j = int(np.argmax(step))
        if step[j] > max_joint_step:
            raise UnreachableError(
                f"Cartesian path waypoint {i}/{len(poses)}: joint {UR10_JOINT_NAMES[j]} would "
                f"jump {step[j]:.3f} rad (> max_joint_step {max_joint_step} rad), i.e. an IK "
                f"branch flip near a singularity; use more waypoints or another path"
            )
        out[i] = q
        q_prev = q
    return out
