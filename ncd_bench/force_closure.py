"""Force closure of a two-finger grasp (paper eqs. 8-10) and GraspNet's score of it.

With ``p1`` the contact of the left (``-y``) finger, ``p2`` the right one and ``n1``, ``n2`` the
**outward** unit normals there, a grasp is force closure at friction ``mu`` iff (the
squeeze-force-closure condition)::

    n1 . (p1 - p2) / |p1 - p2| > c_f   and   n2 . (p2 - p1) / |p2 - p1| > c_f,
    c_f = cos(atan(mu)).

Sign convention: ``p1 - p2`` points from contact 2 *to* contact 1, so each outward normal must
point *away from* the other contact: the squeezing force (along ``-n``) lies inside the friction
cone of half-angle ``atan(mu)`` around the inward normal. A box squeezed across two parallel
faces has ``n1 = -y``, ``n2 = +y``, both sides are exactly 1 and it passes at the lowest ``mu``;
inward normals would make both sides -1. A label's ``mu`` is the smallest of ``mu_levels`` that
passes (0 = none does), as in GraspNet (:func:`force_closure_mu`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from ncd_bench.label_config import LabelConfig

__all__ = ["GRASPNET_SCORE_OFFSET", "force_closure_mu"]

#: GraspNet's score of a force-closure label: ``1.1 - mu`` (lower friction needed = better).
GRASPNET_SCORE_OFFSET = 1.1


def force_closure_mu(
    normal_left: npt.ArrayLike,
    normal_right: npt.ArrayLike,
    closing: npt.ArrayLike,
    mu_levels: Sequence[float] = LabelConfig.mu_levels,
) -> npt.NDArray[np.float32]:
    """Smallest friction coefficient of ``mu_levels`` at which a grasp is force closure.

    Paper eqs. 8-10 with ``p1 - p2 = -|p1 - p2| y`` (the left contact is on the -y side):
    ``-n1 . y > c_f`` and ``n2 . y > c_f`` with ``c_f = cos(atan(mu))`` and outward normals.

    Args:
        normal_left: ``(M, 3)`` outward unit normals at the left (-y) contacts.
        normal_right: ``(M, 3)`` outward unit normals at the right (+y) contacts.
        closing: ``(M, 3)`` unit closing axes y (from the left contact to the right one).
        mu_levels: Ascending friction levels.

    Returns:
        ``(M,)`` float32: the smallest passing level, 0 where none passes.
    """
    n1 = np.asarray(normal_left, dtype=np.float64).reshape(-1, 3)
    n2 = np.asarray(normal_right, dtype=np.float64).reshape(-1, 3)
    y = np.asarray(closing, dtype=np.float64).reshape(-1, 3)
    levels = np.asarray(mu_levels, dtype=np.float64)
    if len(levels) == 0 or np.any(np.diff(levels) <= 0) or np.any(levels <= 0):
        raise ValueError(f"mu_levels must be positive and strictly ascending, got {mu_levels}")
    alignment = np.minimum(-np.einsum("ij,ij->i", n1, y), np.einsum("ij,ij->i", n2, y))
    c_f = np.cos(np.arctan(levels))  # descending in mu
    passes = alignment[:, None] > c_f[None, :]
    first = np.argmax(passes, axis=1)
    return np.where(passes.any(axis=1), levels[first], 0.0).astype(np.float32)
