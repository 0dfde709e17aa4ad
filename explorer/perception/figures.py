"""Pictures of what the perception sees: example images with percepts, error plots.

* ``lane_examples``: camera images with the CNN's marking pixels (red), the fitted ego-lane
  boundaries (green) and the true ones (dashed blue), titled with z and z*.
* ``crop_examples``: camera images with the true (blue) and predicted (orange) row centre
  line drawn on the ground.
* ``error_scatter``: z against z* per environment value.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _ground_line(projector: Any, a: float, c: float, x0: float, x1: float) -> np.ndarray:
    xs = np.linspace(x0, x1, 40)
    return projector.image_of(np.column_stack([xs, a * xs + c]))


def _true_line(state: Sequence[float], y_world: float) -> tuple[float, float]:
    """The world line y = y_world as ``(a, c)`` of ``y = a x + c`` in the vehicle frame."""
    _, y, theta = state
    return math.tan(-theta), (y_world - y) / math.cos(theta)


def lane_examples(
    pipe: Any,
    images: np.ndarray,
    states: np.ndarray,
    envs: Sequence[str],
    path: str | Path,
    *,
    columns: int = 3,
    title: str = "",
) -> None:
    """A grid of GEM camera images with the pipeline's marking pixels and ego-lane lines."""
    import cv2

    from explorer.perception.labels import road_markings
    from explorer.scene import load_spec

    plt = _plt()
    spec = load_spec("gem")
    z, _, fits, prob = pipe.perceive_detailed(images)
    rows = math.ceil(len(images) / columns)
    h, w = images.shape[1:3]
    proj = pipe.projector
    x0, x1 = pipe.geometry.x_min, pipe.geometry.x_max
    with plt.ioff():
        fig, axes = plt.subplots(
            rows, columns, figsize=(4.2 * columns, 2.6 * rows), dpi=80, squeeze=False
        )
        for k, ax in enumerate(axes.ravel()):
            ax.axis("off")
            if k >= len(images):
                continue
            img = images[k].astype(float) / 255.0
            p = np.zeros((h, w), np.float32)
            p[pipe.top :] = cv2.resize(prob[k], (w, h - pipe.top), interpolation=cv2.INTER_LINEAR)
            red = np.clip(p * 1.4 - 0.2, 0, 1)[..., None]
            img = img * (1 - 0.7 * red) + 0.7 * red * np.array([1.0, 0.1, 0.1])
            ax.imshow(np.clip(img, 0.0, 1.0), interpolation="nearest")
            bounds = [ln.y for ln in road_markings(spec.world_config(envs[k]))]
            ego = sorted(bounds, key=abs)[:2]
            for yb in ego:
                uv = _ground_line(proj, *_true_line(states[k], yb), x0, x1)
                ax.plot(uv[:, 0], uv[:, 1], "--", color="#3b7dd8", lw=1.3)
            fit = fits[k]
            if fit.ok:
                for a, c in (fit.left, fit.right):
                    uv = _ground_line(proj, a, c, x0, x1)
                    ax.plot(uv[:, 0], uv[:, 1], "-", color="#2ecc40", lw=1.6)
            d_t, psi_t = -states[k][1], -states[k][2]
            got = (
                f"d {z[k, 0]:+.2f} psi {math.degrees(z[k, 1]):+.1f}"
                if fit.ok
                else f"FLAGGED: {fit.reason}"
            )
            ax.set_title(
                f"{envs[k]}\ntrue d {d_t:+.2f} psi {math.degrees(psi_t):+.1f} | {got}", fontsize=7
            )
            ax.set_xlim(0, w)
            ax.set_ylim(h, 0)
        if title:
            fig.suptitle(title, fontsize=9)
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)


def crop_examples(
    pipe: Any,
    images: np.ndarray,
    states: np.ndarray,
    envs: Sequence[str],
    path: str | Path,
    *,
    columns: int = 5,
    title: str = "",
) -> None:
    """A grid of AgBot camera images with the true and predicted row centre lines."""
    from explorer.perception.lane_geometry import GroundProjector

    plt = _plt()
    z, _ = pipe.perceive(images)
    proj = GroundProjector.for_spec(pipe.camera_spec)
    rows = math.ceil(len(images) / columns)
    h, w = images.shape[1:3]
    with plt.ioff():
        fig, axes = plt.subplots(
            rows, columns, figsize=(2.6 * columns, 3.1 * rows), dpi=90, squeeze=False
        )
        for k, ax in enumerate(axes.ravel()):
            ax.axis("off")
            if k >= len(images):
                continue
            ax.imshow(images[k])
            d_t, psi_t = -states[k][1], -states[k][2]
            # a centre line at perpendicular distance d, direction psi: y = tan(psi) x + d/cos
            for (d, psi), style, colour in (
                ((d_t, psi_t), "--", "#3b7dd8"),
                ((z[k, 0], z[k, 1]), "-", "#ff851b"),
            ):
                if not np.isfinite([d, psi]).all():
                    continue
                uv = _ground_line(proj, math.tan(psi), d / math.cos(psi), 0.6, 6.0)
                ax.plot(uv[:, 0], uv[:, 1], style, color=colour, lw=1.6)
            ax.set_xlim(0, w)
            ax.set_ylim(h, 0)
            ax.set_title(
                f"{envs[k]}\ntrue {d_t:+.3f} m {math.degrees(psi_t):+.1f} deg\n"
                f"CNN  {z[k, 0]:+.3f} m {math.degrees(z[k, 1]):+.1f} deg",
                fontsize=7,
            )
        if title:
            fig.suptitle(title, fontsize=9)
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)


def error_scatter(
    z: np.ndarray,
    truth: np.ndarray,
    flags: np.ndarray,
    envs: Sequence[str],
    path: str | Path,
    title: str = "",
) -> None:
    """z against z* (d and psi), one colour per environment value."""
    plt = _plt()
    envs = np.asarray(envs).astype(str)
    ok = (np.asarray(flags) == 0) & np.isfinite(z).all(axis=1)
    with plt.ioff():
        fig, axes = plt.subplots(1, 2, figsize=(9.5, 4.2), dpi=100)
        for col, (ax, name, unit) in enumerate(zip(axes, ("d", "psi"), ("m", "rad"))):
            lo, hi = float(truth[:, col].min()), float(truth[:, col].max())
            ax.plot([lo, hi], [lo, hi], color="0.5", lw=1)
            for k, env in enumerate(sorted(set(envs.tolist()))):
                m = ok & (envs == env)
                ax.scatter(truth[m, col], z[m, col], s=5, alpha=0.5, color=f"C{k}", label=env)
            ax.set_xlabel(f"{name}* ({unit})")
            ax.set_ylabel(f"{name} ({unit})")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=6, markerscale=2)
        if title:
            fig.suptitle(title, fontsize=9)
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)
