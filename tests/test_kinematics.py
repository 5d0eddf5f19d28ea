"""Tests of the UR10 kinematics: constants, FK, analytic IK, Jacobian and Cartesian paths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ncd_bench.exceptions import NcdBenchError, UnreachableError
from ncd_bench.kinematics import (
    UR10_DH,
    UR10_HOME_Q,
    UR10_JOINT_NAMES,
    UR10_LIMITS,
    UR10_LINK_MASSES,
    DHParameters,
    JointLimits,
    cartesian_path_ik,
    forward_kinematics,
    ik_all,
    ik_error,
    interpolate_cartesian,
    jacobian,
    solve_ik,
)

LO = np.asarray(UR10_LIMITS.lower)
HI = np.asarray(UR10_LIMITS.upper)


def _random_q(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(LO, HI, size=(n, 6))


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def _pose(R: np.ndarray, p: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi)


# --- constants ------------------------------------------------------------------------------


def test_constants_match_published_tables() -> None:
    assert UR10_DH.a == (0.0, -0.612, -0.5723, 0.0, 0.0, 0.0)
    assert UR10_DH.d == (0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922)
    assert np.allclose(UR10_DH.alpha, (np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0))
    assert UR10_JOINT_NAMES == (
        "shoulder_pan",
        "shoulder_lift",
        "elbow",
        "wrist_1",
        "wrist_2",
        "wrist_3",
    )
    assert np.allclose(UR10_LIMITS.upper, [2 * np.pi] * 2 + [np.pi] + [2 * np.pi] * 3)
    assert np.allclose(UR10_LIMITS.lower, -np.asarray(UR10_LIMITS.upper))
    assert np.allclose(np.degrees(UR10_LIMITS.velocity), [120, 120, 180, 180, 180, 180])
    assert UR10_LIMITS.effort == (330.0, 330.0, 150.0, 56.0, 56.0, 56.0)
    assert dict(UR10_LINK_MASSES) == {
        "base": 4.0,
        "shoulder": 7.778,
        "upper_arm": 12.93,
        "forearm": 3.87,
        "wrist_1": 1.96,
        "wrist_2": 1.96,
        "wrist_3": 0.202,
    }
    with pytest.raises(TypeError):
        UR10_LINK_MASSES["base"] = 1.0  # type: ignore[index]
    with pytest.raises(ValueError):
        DHParameters(a=(0.0,) * 5, d=(0.0,) * 6, alpha=(0.0,) * 6)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        JointLimits((1.0,) * 6, (0.0,) * 6, (1.0,) * 6, (1.0,) * 6)
    assert UR10_LIMITS.contains(UR10_HOME_Q)
    assert not UR10_LIMITS.contains([0, 0, 3.5, 0, 0, 0])


# --- forward kinematics ---------------------------------------------------------------------


def test_fk_zero_pose_by_hand() -> None:
    # Worked by hand from T_i = Rz(0) Tz(d_i) Tx(a_i) Rx(alpha_i):
    #   frame 1: origin (0, 0, d1), R = Rx(pi/2)   -> z1 = -y
    #   frames 2, 3: move a2 then a3 along x        -> origin (a2 + a3, 0, d1)
    #   frame 4: d4 along z3 = -y, R = Rx(pi)       -> origin (a2 + a3, -d4, d1), z4 = -z
    #   frame 5: d5 along z4 = -z, R = Rx(pi/2)     -> origin (a2 + a3, -d4, d1 - d5), z5 = -y
    #   frame 6: d6 along z5 = -y, R = Rx(pi/2)
    # so the flange is at x = -(0.612 + 0.5723) = -1.1843, y = -(0.163941 + 0.0922) = -0.256141,
    # z = 0.1273 - 0.1157 = 0.0116, with x6 = x, y6 = z, z6 = -y (tool axis along base -y).
    T = forward_kinematics(np.zeros(6))
    assert np.allclose(T[:3, 3], [-1.1843, -0.256141, 0.0116], atol=1e-12)
    assert np.allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)


def test_fk_home_pose_points_tool_down() -> None:
    # Upper arm vertical (height d1 + |a2|), forearm horizontal along -x (|a3|), the wrist_2
    # offset d5 further along -x, the shoulder/wrist_1 offset d4 along -y, and the flange d6 below
    # the wrist_2 axis: p = (-(|a3| + d5), -d4, d1 + |a2| - d6) = (-0.688, -0.163941, 0.6471).
    T = forward_kinematics(UR10_HOME_Q)
    assert np.allclose(T[:3, 2], [0, 0, -1], atol=1e-12)  # flange z (tool axis) points down
    assert np.allclose(T[:3, 3], [-(0.5723 + 0.1157), -0.163941, 0.1273 + 0.612 - 0.0922])


def _urdf_chain(q: np.ndarray) -> np.ndarray:
    """Independent FK: the ur_description URDF chain base_link_inertia -> tool0, with the joint
    origins of config/ur10/default_kinematics.yaml (each joint rotates about its local z)."""

    def rpy(r: float, p: float, y: float) -> np.ndarray:
        return _rot("z", y) @ _rot("y", p) @ _rot("x", r)

    origins = [
        ((0, 0, 0.1273), (0, 0, 0)),
        ((0, 0, 0), (1.570796327, 0, 0)),
        ((-0.612, 0, 0), (0, 0, 0)),
        ((-0.5723, 0, 0.163941), (0, 0, 0)),
        ((0, -0.1157, -2.373046667922381e-11), (1.570796327, 0, 0)),
        ((0, 0.0922, -1.891053610911353e-11), (1.570796326589793, np.pi, np.pi)),
    ]
    T = np.eye(4)
    for (xyz, angles), qi in zip(origins, q, strict=True):
        T = T @ _pose(rpy(*angles), xyz) @ _pose(_rot("z", qi), (0, 0, 0))
    T = T @ _pose(rpy(0, -np.pi / 2, -np.pi / 2), (0, 0, 0))  # wrist_3_link -> flange
    return T @ _pose(rpy(np.pi / 2, 0, np.pi / 2), (0, 0, 0))  # flange -> tool0


def test_fk_matches_ur_description_urdf_chain() -> None:
    # DH frame 0 = URDF base_link_inertia (= ROS 'base'), DH frame 6 = URDF tool0, same joint
    # zero: the yaml angles are rounded to 1e-9 rad, hence the tolerance.
    rng = np.random.default_rng(1)
    for q in _random_q(rng, 20):
        assert np.allclose(forward_kinematics(q), _urdf_chain(q), atol=1e-7)


def test_batched_fk_equals_looped_fk() -> None:
    rng = np.random.default_rng(2)
    qs = _random_q(rng, 50)
    T_tool = _pose(_rot("y", -np.pi / 2), (0.0, 0.0, 0.16))
    batch = forward_kinematics(qs, T_flange_tool=T_tool)
    assert batch.shape == (50, 4, 4)
    for q, T in zip(qs, batch, strict=True):
        assert np.allclose(T, forward_kinematics(q, T_flange_tool=T_tool), atol=1e-14)
    assert np.allclose(batch, forward_kinematics(qs) @ T_tool, atol=1e-14)


def test_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    T_tool = _pose(np.eye(3), (0.0, 0.0, 0.16))
    for q in _random_q(rng, 5):
        J = jacobian(q, T_flange_tool=T_tool)
        T0 = forward_kinematics(q, T_flange_tool=T_tool)
        h = 1e-7
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            T1 = forward_kinematics(q + dq, T_flange_tool=T_tool)
            v = (T1[:3, 3] - T0[:3, 3]) / h
            W = (T1[:3, :3] @ T0[:3, :3].T - np.eye(3)) / h  # ~ [omega]_x
            w = np.array([W[2, 1], W[0, 2], W[1, 0]])
            assert np.allclose(J[:3, i], v, atol=1e-5)
            assert np.allclose(J[3:, i], w, atol=1e-5)
    assert jacobian(_random_q(rng, 4)).shape == (4, 6, 6)


# --- inverse kinematics ---------------------------------------------------------------------


def test_ik_round_trip_random_poses() -> None:
    rng = np.random.default_rng(4)
    T_tool = _pose(_rot("y", -np.pi / 2), (0.0, 0.0, 0.16))
    worst = [0.0, 0.0]
    for k, q in enumerate(_random_q(rng, 300)):
        tool = T_tool if k % 3 == 0 else None  # also exercise the tool transform
        T = forward_kinematics(q, T_flange_tool=tool)
        q_ik = solve_ik(T, T_flange_tool=tool)
        assert UR10_LIMITS.contains(q_ik, tol=0.0)
        pos, rot = ik_error(q_ik, T, T_flange_tool=tool)
        assert pos < 1e-3 and rot < 1e-2  # the brief's requirement ...
        worst = [max(worst[0], pos), max(worst[1], rot)]
    assert worst[0] < 1e-8 and worst[1] < 1e-8  # ... and what the closed form actually achieves


def test_ik_all_eight_solutions_for_generic_pose() -> None:
    q = np.array([0.3, -1.2, 1.4, -0.8, 1.1, 0.5])
    T = forward_kinematics(q)
    sols = ik_all(T)
    assert sols.shape == (8, 6)
    for s in sols:
        assert max(ik_error(s, T)) < 1e-10
    # distinct, and the generating configuration is one of them
    for i in range(8):
        for j in range(i + 1, 8):
            assert _angle_diff(sols[i], sols[j]).max() > 1e-3
    assert _angle_diff(sols, q).max(axis=1).min() < 1e-9
    # the 2 x 2 x 2 branch structure: two shoulder values, q5 in +- pairs, q3 in +- pairs
    assert len(np.unique(np.round(sols[:, 0], 6))) == 2
    assert np.allclose(np.sort(np.abs(sols[:, 2]))[::2], np.sort(np.abs(sols[:, 2]))[1::2])


def test_far_pose_is_unreachable() -> None:
    T = _pose(np.eye(3), (2.0, 0.0, 0.5))
    assert ik_all(T).shape == (0, 6)
    with pytest.raises(UnreachableError, match="out of reach"):
        solve_ik(T)
    assert issubclass(UnreachableError, NcdBenchError)


def test_pose_inside_shoulder_cylinder_is_unreachable() -> None:
    # Tool pointing down with the wrist centre on the base axis: r = 0 < d4.
    T = _pose(_rot("x", np.pi), (0.0, 0.0, 0.8 + UR10_DH.d[5]))
    with pytest.raises(UnreachableError, match="shoulder-offset cylinder"):
        solve_ik(T)


def test_joint_limits_are_enforced() -> None:
    q = np.array([0.3, -1.2, 1.4, -0.8, 1.1, 0.5])
    T = forward_kinematics(q)
    # Restrict shoulder_lift to a band that none of the 8 solutions (nor their 2 pi
    # equivalents) falls in: every solution then violates a limit.
    sols = ik_all(T)
    assert np.all(_angle_diff(sols[:, 1], 1.5) > 0.3)
    tight = JointLimits(
        lower=(-6.3, 1.3, -3.2, -6.3, -6.3, -6.3),
        upper=(6.3, 1.7, 3.2, 6.3, 6.3, 6.3),
        velocity=UR10_LIMITS.velocity,
        effort=UR10_LIMITS.effort,
    )
    with pytest.raises(UnreachableError, match="joint limits"):
        solve_ik(T, limits=tight)
    # Limiting the elbow to [-pi, 0] leaves only the negative-elbow branches, even for a seed
    # right at a positive-elbow solution.
    neg_elbow = JointLimits(
        lower=UR10_LIMITS.lower,
        upper=UR10_LIMITS.upper[:2] + (0.0,) + UR10_LIMITS.upper[3:],
        velocity=UR10_LIMITS.velocity,
        effort=UR10_LIMITS.effort,
    )
    q_ik = solve_ik(T, q_seed=q, limits=neg_elbow)
    assert q_ik[2] <= 0.0 and max(ik_error(q_ik, T)) < 1e-9
    assert _angle_diff(sols, q_ik).max(axis=1).min() < 1e-9


def test_equivalent_angles_are_used_within_limits() -> None:
    # With +-2 pi joints the seed picks between q and q - 2 pi.
    q = np.array([0.3, -1.2, 1.4, -0.8, 1.1, 0.5])
    T = forward_kinematics(q)
    shifted = q + np.array([-2 * np.pi, 0, 0, 2 * np.pi, 0, -2 * np.pi])
    q_ik = solve_ik(T, q_seed=shifted + 0.01)
    assert np.allclose(q_ik, shifted, atol=1e-9)


def test_seed_near_a_solution_returns_it() -> None:
    rng = np.random.default_rng(5)
    q = np.array([0.3, -1.2, 1.4, -0.8, 1.1, 0.5])
    T = forward_kinematics(q)
    for s in ik_all(T):
        seed = s + rng.normal(0.0, 0.05, 6)
        assert np.allclose(solve_ik(T, q_seed=seed), s, atol=1e-9)


def test_wrist_singularity_is_solved_with_seed_wrist_3() -> None:
    # q5 = 0: axes 4 and 6 align, only q4 + q6 is determined; the seed's q6 is kept.
    q = np.array([0.4, -1.3, 1.5, -1.0, 0.0, 0.7])
    T = forward_kinematics(q)
    q_ik = solve_ik(T, q_seed=q + 0.02)
    assert max(ik_error(q_ik, T)) < 1e-9
    assert abs(q_ik[5] - (q[5] + 0.02)) < 1e-9
    # Exactly singular wrists (q5 = 0 or pi), some with a straight elbow too, from the default
    # seed: its q6 often leaves the elbow triangle open, so another q6 must be chosen.
    rng = np.random.default_rng(6)
    for k, q in enumerate(_random_q(rng, 60)):
        q[4] = (0.0, np.pi, -1e-10)[k % 3]
        if k % 4 == 0:
            q[2] = 0.0
        T = forward_kinematics(q)
        assert max(ik_error(solve_ik(T), T)) < 1e-8


def test_invalid_inputs_raise_value_error() -> None:
    with pytest.raises(ValueError):
        forward_kinematics(np.zeros(5))
    with pytest.raises(ValueError):
        solve_ik(np.eye(4) * 2.0)  # scaled, not a rigid transform
    with pytest.raises(ValueError):
        solve_ik(np.eye(3))
    bad = DHParameters(a=(0.1,) + UR10_DH.a[1:], d=UR10_DH.d, alpha=UR10_DH.alpha)
    with pytest.raises(ValueError, match="UR geometry"):
        ik_all(forward_kinematics(np.zeros(6)), dh=bad)


# --- Cartesian paths ------------------------------------------------------------------------


def test_interpolate_cartesian_is_straight_and_slerped() -> None:
    T0 = _pose(_rot("x", np.pi), (-0.7, -0.2, 0.3))
    T1 = _pose(_rot("x", np.pi) @ _rot("z", 0.6), (-0.6, 0.1, 0.2))
    W = interpolate_cartesian(T0, T1, 11)
    assert W.shape == (11, 4, 4)
    assert np.allclose(W[0], T0) and np.allclose(W[-1], T1)
    d = W[:, :3, 3] - T0[:3, 3]
    u = (T1[:3, 3] - T0[:3, 3]) / np.linalg.norm(T1[:3, 3] - T0[:3, 3])
    assert np.allclose(d - np.outer(d @ u, u), 0.0, atol=1e-12)  # on the line
    assert np.allclose(np.diff(d @ u), np.diff(d @ u)[0])  # evenly spaced
    angles = [ik_error(np.zeros(6), w)[1] for w in W]  # sanity: valid rotations
    assert all(np.isfinite(angles))
    rel = [np.arccos(np.clip((np.trace(T0[:3, :3].T @ w[:3, :3]) - 1) / 2, -1, 1)) for w in W]
    assert np.allclose(rel, np.linspace(0, 0.6, 11), atol=1e-7)


def test_cartesian_path_20cm_line_without_branch_flip() -> None:
    T_tool = _pose(_rot("y", -np.pi / 2), (0.0, 0.0, 0.16))
    q0 = np.array([0.2, -1.6, 1.7, -1.7, -1.57, 0.3])
    T_start = forward_kinematics(q0, T_flange_tool=T_tool)
    T_goal = T_start.copy()
    T_goal[:3, 3] += 0.2 * T_start[:3, 0]  # 20 cm along the tool's approach axis
    W = interpolate_cartesian(T_start, T_goal, 41)
    Q = cartesian_path_ik(W, q0, T_flange_tool=T_tool)
    assert Q.shape == (41, 6)
    assert np.allclose(Q[0], q0, atol=1e-9)
    assert np.abs(np.diff(Q, axis=0)).max() < 0.05  # smooth: no branch flip
    for q, T in zip(Q, W, strict=True):
        assert max(ik_error(q, T, T_flange_tool=T_tool)) < 1e-9
    # A too-small step threshold reports the jump as UnreachableError.
    with pytest.raises(UnreachableError, match="jump"):
        cartesian_path_ik(W[::20], q0, T_flange_tool=T_tool, max_joint_step=1e-3)


def test_failed_verification_raises_instead_of_approximating() -> None:
    # A tolerance no floating-point residual can meet: every analytic solution fails the FK
    # check, and solve_ik must say so rather than return the best approximate one.
    T = forward_kinematics(np.array([0.3, -1.2, 1.4, -0.8, 1.1, 0.5]))
    with pytest.raises(UnreachableError, match="singular"):
        solve_ik(T, pos_tol=1e-300, rot_tol=1e-300)
