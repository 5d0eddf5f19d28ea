"""Draw the Grasp Safety Region in the grasp frame: ``docs/gsr.png``.

Top view (x-y, the closing plane) and side view (x-z) of the GSR volumes of
``ncd_bench.gsr`` for the default 2F-85 spec and an example grasp, with every dimension
labelled. All sizes come from ``ncd_bench.gripper``.

Usage::

    .venv/bin/python docs/make_gsr_figure.py [--out docs/gsr.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from ncd_bench.gripper import ROBOTIQ_2F85, GripperSpec  # noqa: E402

# Example grasp shown in the figure [m].
_WIDTH = 0.060
_DEPTH = 0.020
_MM = 1000.0  # the figure is drawn in millimetres

_COLORS = {
    "finger": "#d62728",
    "palm": "#ff7f0e",
    "approach": "#1f77b4",
    "closing": "#2ca02c",
}


def _box(
    ax: Axes, x0: float, x1: float, y0: float, y1: float, kind: str, label: str | None
) -> None:
    """A GSR box (filled) or the closing region (hatched, not part of the GSR)."""
    hatch = kind == "closing"
    ax.add_patch(
        Rectangle(
            (x0 * _MM, y0 * _MM),
            (x1 - x0) * _MM,
            (y1 - y0) * _MM,
            facecolor="none" if hatch else _COLORS[kind],
            edgecolor=_COLORS[kind],
            alpha=1.0 if hatch else 0.35,
            hatch="///" if hatch else None,
            lw=1.5,
            label=label,
        )
    )


def _dim(
    ax: Axes,
    p0: tuple[float, float],
    p1: tuple[float, float],
    text: str,
    offset: tuple[float, float],
) -> None:
    """A dimension arrow between two points (in metres) with its label offset (in mm)."""
    a = (p0[0] * _MM, p0[1] * _MM)
    b = (p1[0] * _MM, p1[1] * _MM)
    ax.annotate(
        "", xy=b, xytext=a, arrowprops={"arrowstyle": "<->", "lw": 1.0, "shrinkA": 0, "shrinkB": 0}
    )
    mid = ((a[0] + b[0]) / 2 + offset[0], (a[1] + b[1]) / 2 + offset[1])
    ax.text(
        *mid,
        text,
        ha="center",
        va="center",
        fontsize=8.5,
        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.85},
    )


def draw(spec: GripperSpec, out: Path) -> None:
    """Render the two views for ``spec`` and the example grasp to ``out``."""
    w, d = _WIDTH, _DEPTH
    wf, length, base, sweep, h = (
        spec.finger_width,
        spec.finger_length,
        spec.base_depth,
        spec.approach_distance,
        spec.height,
    )
    outer = w / 2 + wf
    x_finger, x_palm, x_sweep = d - length, d - length - base, d - length - base - sweep

    fig, (top, side) = plt.subplots(
        2, 1, figsize=(9.0, 8.6), gridspec_kw={"height_ratios": [outer * 2 + 0.062, h + 0.022]}
    )

    # --- top view: the closing plane (x approach, y closing) -------------------------------
    _box(top, x_finger, d, -outer, -w / 2, "finger", "fingers (GSR)")
    _box(top, x_finger, d, w / 2, outer, "finger", None)
    _box(top, x_palm, x_finger, -outer, outer, "palm", "palm / base (GSR)")
    _box(top, x_sweep, x_palm, -outer, outer, "approach", "approach sweep (GSR)")
    _box(
        top,
        x_finger,
        d,
        -w / 2,
        w / 2,
        "closing",
        "closing region (not GSR; counted by empty_grasps)",
    )
    label_box = {"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.85}
    top.plot([0], [0], "k+", ms=10, mew=2)
    top.text(-2, 4, "grasp centre x", fontsize=8.5, ha="right", bbox=label_box)
    top.plot([0, 0], [-w / 2 * _MM, w / 2 * _MM], "ko", ms=4)
    top.text(
        -2, -w / 2 * _MM + 4, "contact R(0, -w/2, 0) + x", fontsize=8.5, ha="right", bbox=label_box
    )
    top.text(
        -2, w / 2 * _MM - 6, "contact R(0, +w/2, 0) + x", fontsize=8.5, ha="right", bbox=label_box
    )
    # Grasp-frame axes, drawn beside the gripper so they do not hide the volumes.
    ox, oy = (d + 0.016) * _MM, -0.028 * _MM
    arrow = {"arrowstyle": "->", "lw": 1.5}
    top.annotate("", xy=(ox + 14, oy), xytext=(ox, oy), arrowprops=arrow)
    top.annotate("", xy=(ox, oy + 14), xytext=(ox, oy), arrowprops=arrow)
    top.text(ox + 15, oy, "x = approach v", va="center", fontsize=8.5)
    top.text(ox + 2, oy + 12, "y = closing", ha="left", fontsize=8.5)
    top.text(ox - 2, oy - 4, "z out of page", ha="left", va="top", fontsize=8.5)
    top.axvline(d * _MM, color="k", lw=0.8, ls=":")
    top.text(d * _MM + 1, outer * _MM + 13, "fingertips x = d", fontsize=8.5)

    y_dims = -outer - 0.014  # row of x dimensions below the drawing
    _dim(top, (x_finger, y_dims), (d, y_dims), f"L = {length * _MM:.0f}", (0, -4))
    _dim(top, (x_palm, y_dims), (x_finger, y_dims), f"b = {base * _MM:.0f}", (0, -4))
    _dim(
        top,
        (x_sweep, y_dims),
        (x_palm, y_dims),
        f"a = {sweep * _MM:.0f} (pre-grasp stand-off)",
        (0, -4),
    )
    _dim(top, (0, outer + 0.006), (d, outer + 0.006), f"d = {d * _MM:.0f}", (0, 4))
    top.plot([0, 0], [outer * _MM, (outer + 0.008) * _MM], "k:", lw=0.8)
    _dim(top, (d + 0.006, -w / 2), (d + 0.006, w / 2), f"w = {w * _MM:.0f}", (9, 8))
    _dim(top, (d + 0.006, w / 2), (d + 0.006, outer), f"w_f = {wf * _MM:.0f}", (12, 0))
    top.set_title(
        f"Grasp Safety Region, top view (x-y), |z| < h/2; example w = {w * _MM:.0f} mm, "
        f"d = {d * _MM:.0f} mm (all mm)",
        fontsize=10,
    )
    top.set_xlim((x_sweep - 0.008) * _MM, (d + 0.062) * _MM)
    top.set_ylim((-outer - 0.028) * _MM, (outer + 0.034) * _MM)
    top.set_aspect("equal")
    top.legend(loc="upper left", fontsize=8, framealpha=0.9, ncol=2)
    top.set_xlabel("x [mm]")
    top.set_ylabel("y [mm]")

    # --- side view: x-z; every volume spans |z| < h/2 -----------------------------------------
    _box(side, x_finger, d, -h / 2, h / 2, "finger", None)
    _box(side, x_palm, x_finger, -h / 2, h / 2, "palm", None)
    _box(side, x_sweep, x_palm, -h / 2, h / 2, "approach", None)
    for x0, x1, name in [
        (x_finger, d, "fingers"),
        (x_palm, x_finger, "palm"),
        (x_sweep, x_palm, "approach sweep"),
    ]:
        side.text((x0 + x1) / 2 * _MM, 4, name, ha="center", va="center", fontsize=8.5)
    side.plot([0], [0], "k+", ms=10, mew=2)
    side.text(2, -5, "grasp centre", fontsize=8)
    _dim(side, (d + 0.006, -h / 2), (d + 0.006, h / 2), f"h = {h * _MM:.0f}", (10, 0))
    _dim(
        side,
        (x_sweep, -h / 2 - 0.006),
        (d, -h / 2 - 0.006),
        f"L + b + a = {(length + base + sweep) * _MM:.0f} behind the fingertips",
        (0, -4),
    )
    side.set_title(
        "side view (x-z): all volumes share the slab |z| < h/2 (z = x cross y)", fontsize=10
    )
    side.set_xlim(*top.get_xlim())
    side.set_ylim((-h / 2 - 0.016) * _MM, (h / 2 + 0.006) * _MM)
    side.set_aspect("equal")
    side.set_xlabel("x [mm]")
    side.set_ylabel("z [mm]")

    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=150)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("gsr.png"))
    draw(ROBOTIQ_2F85, parser.parse_args().out)


if __name__ == "__main__":
    main()
