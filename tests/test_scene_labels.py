"""Labels agree with the picture.

The ground truth z* = (d*, psi*) of a state places the lane (row) centre line in the
vehicle's frame: it runs at angle psi* with perpendicular offset d* to the left. The test
builds the lines the label implies (lane markings or crop rows, parallel to that centre
line at the scene's offsets), projects them into the image with the camera model, and
checks them against what was rendered: the segmentation of the marking (stalk) bodies
peaks exactly on the projected lines and not beside them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from explorer.scene import load_scene
from explorer.systems import get_system


def label_line(state, truth, offset: float, s: np.ndarray, z: float) -> np.ndarray:
    """World points of the line at road offset ``offset`` implied by the label ``truth``."""
    x, y, theta = state
    d, psi = truth
    lateral = d + offset
    f = np.cos(psi) * s - np.sin(psi) * lateral  # vehicle frame: forward, left
    left = np.sin(psi) * s + np.cos(psi) * lateral
    return np.stack(
        [
            x + f * math.cos(theta) - left * math.sin(theta),
            y + f * math.sin(theta) + left * math.cos(theta),
            np.full_like(s, z),
        ],
        axis=1,
    )


def hit_fraction(
    scene, state, env, layers, roles, truth, offset, s, z, depth_tolerance: float | None = None
) -> tuple[float, int]:
    """Fraction of the line's points whose pixel shows one of ``roles`` (and, with a
    ``depth_tolerance``, at the point's own depth: not an occluder in front of it)."""
    camera = scene.camera(state, env)
    world = scene.world(env)
    uv, depth = camera.project_with_depth(label_line(state, truth, offset, s, z))
    inside = camera.in_image(uv, margin=1)
    if inside.sum() == 0:
        return 0.0, 0
    cols, rows = np.rint(uv[inside]).astype(int).T
    ids = layers["segmentation"][rows, cols]
    hits = np.array([bool(roles & world.body_roles.get(int(i), frozenset())) for i in ids])
    if depth_tolerance is not None:
        hits &= np.abs(layers["depth"][rows, cols] - depth[inside]) < depth_tolerance
    return float(np.mean(hits)), int(inside.sum())


def sweep(scene, state, env, layers, roles, truth, line, deltas, s, z, depth_tolerance=None):
    fractions, counts = [], []
    for delta in deltas:
        f, n = hit_fraction(
            scene, state, env, layers, roles, truth, line + delta, s, z, depth_tolerance
        )
        fractions.append(f)
        counts.append(n)
    return np.array(fractions), np.array(counts)


GEM_STATES = [(10.0, 0.0, 0.0), (17.0, 1.2, 0.2), (23.0, -1.1, -0.26), (31.0, -0.6, 0.15)]


@pytest.mark.parametrize("road", ["2lane", "4lane", "6lane"])
def test_gem_labels_match_lane_markings(road):
    scene = load_scene("gem")
    system = get_system("gem")
    env = f"road={road},light=day"
    geometry = scene.geometry(env)
    ego = geometry["ego_lane"]
    kinds = geometry["marking_kinds"]
    deltas = np.round(np.arange(-0.6, 0.601, 0.05), 3)
    s = np.linspace(2.0, 22.0, 400)
    for state in GEM_STATES:
        truth = system.ground_truth(np.array(state))
        layers = scene.render_layers(state, env, seed=0)
        for k in (ego, ego + 1):  # the ego lane's right and left markings
            line = geometry["lane_boundaries"][k]
            fractions, counts = sweep(
                scene, state, env, layers, {"marking"}, truth, line, deltas, s, 0.0
            )
            if counts.min() < 40:
                continue  # this marking is mostly out of view from here
            peak = deltas[int(np.argmax(fractions))]
            assert abs(peak) <= 0.1, (state, k, peak, fractions)
            assert fractions.max() > (0.6 if kinds[k] != "dashed" else 0.12), (state, k)
            far = np.abs(deltas) >= 0.4
            assert fractions[far].max() < 0.05, (state, k, fractions)
    # the labels are not trivially satisfied: a sign error in d* would miss the markings
    state = (10.0, 0.8, 0.0)
    truth = system.ground_truth(np.array(state))
    layers = scene.render_layers(state, env, seed=0)
    right = geometry["lane_boundaries"][ego]
    good, _ = hit_fraction(scene, state, env, layers, {"marking"}, truth, right, s, 0.0)
    bad, _ = hit_fraction(scene, state, env, layers, {"marking"}, -truth, right, s, 0.0)
    assert good > (0.6 if kinds[ego] != "dashed" else 0.12) and bad < 0.05


AGBOT_STATES = [(1.0, 0.0, 0.0), (4.5, 0.2, 0.3), (9.3, -0.22, -0.45), (15.0, 0.1, -0.2)]


@pytest.mark.parametrize("field", ["baby", "small", "adult", "early", "late"])
def test_agbot_labels_match_crop_rows(field):
    """Stalk bases seen at their own depth along lines parallel to each labelled row.

    A point of such a line counts when its pixel shows a stalk at the point's depth (not
    a stalk in front of it), so only stalks standing on the line count; their fraction
    must peak on the labelled row and vanish a stalk's width or two beside it.
    """
    scene = load_scene("agbot")
    system = get_system("agbot")
    env = f"field={field}"
    rows = scene.geometry(env)["rows"]
    mid = len(rows) // 2
    deltas = np.round(np.arange(-0.2, 0.201, 0.02), 3)
    s = np.linspace(0.3, 4.0, 400)
    checked = 0
    for state in AGBOT_STATES:
        truth = system.ground_truth(np.array(state))
        layers = scene.render_layers(state, env, seed=0)
        for line in (rows[mid - 1], rows[mid]):  # the rows right and left of the robot
            fractions, counts = sweep(
                scene,
                state,
                env,
                layers,
                {"stalk"},
                truth,
                line,
                deltas,
                s,
                0.02,
                depth_tolerance=0.1,
            )
            if counts.min() < 40 or fractions.max() < 0.05:
                continue  # this row is out of view or hidden by leaves from here
            checked += 1
            peak = deltas[int(np.argmax(fractions))]
            assert abs(peak) <= 0.04, (state, line, peak, fractions)
            assert fractions[np.abs(deltas) >= 0.12].max() < 0.35 * fractions.max(), (
                state,
                line,
                fractions,
            )
    assert checked >= 3
