"""Lane geometry: IPM, grouping and line fits on synthetic markings give m*(x) exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from explorer.errors import ExplorerError
from explorer.perception import lane_geometry as G
from explorer.perception.labels import road_markings
from explorer.scene import load_spec
from explorer.systems import get_system

SPEC = load_spec("gem")
CAMERA = SPEC.camera
PROJ = G.GroundProjector.for_spec(CAMERA)
GEM = get_system("gem")
ENVS = SPEC.space.labels()

# states over the whole partition domain, corners included
STATES = [
    (5.0, 0.6, 0.1),
    (0.0, -1.2, -math.pi / 12),
    (31.0, 1.2, math.pi / 12),
    (12.0, 0.0, 0.0),
    (7.5, -0.45, 0.2),
    (22.0, 1.05, -0.17),
]


def _marking_points(state, env, spacing=0.05):
    """Exact pixels of the painted lines' centre lines (no rasterisation)."""
    camera = CAMERA.at(state)
    pts = []
    for line in road_markings(SPEC.world_config(env)):
        for a, b in line.pieces(state[0] - 5.0, state[0] + 40.0):
            xs = np.arange(a, b, spacing)
            pts.append(np.column_stack([xs, np.full_like(xs, line.y), np.zeros_like(xs)]))
    pts = np.concatenate(pts)
    uv, depth = camera.project_with_depth(pts)
    keep = (depth > 0.5) & camera.in_image(uv)
    return uv[keep]


def test_homography_matches_camera_back_projection():
    cam0 = CAMERA.at((0.0, 0.0, 0.0))
    rng = np.random.default_rng(0)
    uv = np.column_stack(
        [
            rng.uniform(0, CAMERA.width - 1, 200),
            rng.uniform(PROJ.horizon_v + 2, CAMERA.height - 1, 200),
        ]
    )
    np.testing.assert_allclose(PROJ.ground(uv), cam0.pixel_to_ground(uv)[:, :2], atol=1e-9)
    np.testing.assert_allclose(PROJ.image_of(PROJ.ground(uv)), uv, atol=1e-9)
    above = np.array([[100.0, PROJ.horizon_v - 5.0]])
    assert np.isnan(PROJ.ground(above)).all()


@pytest.mark.parametrize("parallel", [False, True])
@pytest.mark.parametrize("env", ENVS)
@pytest.mark.parametrize("state", STATES)
def test_exact_points_give_exact_percept(state, env, parallel):
    """Exact marking pixels -> IPM -> grouping -> line fits -> (d, psi) = m*(x)."""
    uv = _marking_points(state, env)
    fit = G.fit_ego_lane(PROJ.ground(uv), config=G.GeometryConfig(parallel=parallel))
    assert fit.ok, fit.reason
    truth = GEM.ground_truth(np.array(state))
    np.testing.assert_allclose([fit.d, fit.psi], truth, atol=1e-9)
    assert fit.d == pytest.approx(-state[1], abs=1e-9)
    assert fit.psi == pytest.approx(-state[2], abs=1e-9)


@pytest.mark.parametrize("parallel", [False, True])
@pytest.mark.parametrize("shape, top", [(None, 0), ((128, 256), 0), ((96, 256), 64)])
@pytest.mark.parametrize("state", STATES)
def test_rasterised_masks_give_percept_within_a_pixel(state, shape, top, parallel):
    """A perfect rasterised mask (camera or network resolution): pixel quantisation only.

    Rasterised far dashes are a few pixels, so the error is centimetres, not zero (a
    six-lane road's ego lane has two dashed boundaries: the harder case). Fitting each
    boundary alone (the default, as the paper) leaves the dashes' slope error in.
    """
    config = G.GeometryConfig(parallel=parallel)
    if parallel:
        tol_d, tol_psi = (0.03, math.radians(0.15)) if shape is None else (0.06, math.radians(0.3))
    else:
        tol_d, tol_psi = (0.10, math.radians(0.6)) if shape is None else (0.25, math.radians(1.2))
    for env in ("road=2lane,light=day", "road=4lane,light=day", "road=6lane,light=dawn"):
        camera = CAMERA.at(state)
        mask = G.marking_mask(camera, road_markings(SPEC.world_config(env)), shape=shape, top=top)
        fit = G.fit_mask(mask, PROJ, config, top=top)
        assert fit.ok, fit.reason
        assert abs(fit.d + state[1]) < tol_d
        assert abs(fit.psi + state[2]) < tol_psi
        # the two boundaries of the ego lane are the painted lines around y = 0
        width = (fit.left[1] - fit.right[1]) * math.cos(fit.psi)
        assert width == pytest.approx(4.2, abs=0.06 if parallel else 0.3)


def test_percept_convention_matches_ground_truth_sign():
    """Vehicle left of centre (y > 0) -> d < 0; heading left (theta > 0) -> psi < 0."""
    fit = G.fit_ego_lane(PROJ.ground(_marking_points((3.0, 0.8, 0.15), "road=2lane,light=day")))
    assert fit.d < 0 and fit.psi < 0


def test_flags_instead_of_inventing_a_number():
    env = "road=2lane,light=day"
    camera = CAMERA.at((5.0, 0.3, 0.05))
    lines = road_markings(SPEC.world_config(env))
    empty = np.zeros((CAMERA.height, CAMERA.width), np.uint8)
    fit = G.fit_mask(empty, PROJ)
    assert not fit.ok and fit.flag == G.FLAG_NO_LANE and math.isnan(fit.d)
    assert fit.reason == "too few marking points"
    # only the right-hand boundary painted: no left boundary -> flagged
    right_only = [ln for ln in lines if ln.y < 0]
    fit = G.fit_mask(G.marking_mask(camera, right_only), PROJ)
    assert fit.flag == G.FLAG_NO_LANE and fit.reason == "no boundary on the left"
    assert math.isnan(fit.psi)
    # the boundaries too far apart for a lane -> flagged
    wide = [G.MarkingLine(-2.1), G.MarkingLine(4.5)]
    fit = G.fit_mask(G.marking_mask(camera, wide), PROJ)
    assert fit.reason == "implausible lane width"
    # noise pixels alone: flagged, not a number
    rng = np.random.default_rng(1)
    noise = (rng.random((CAMERA.height, CAMERA.width)) > 0.995).astype(np.uint8)
    assert not G.fit_mask(noise, PROJ).ok


def test_dashes_and_phase():
    line = G.MarkingLine(0.0, dash=3.0, gap=9.0, phase=1.0, x_extent=(-50.0, 50.0))
    assert line.pieces(0.0, 14.0) == [(1.0, 4.0), (13.0, 14.0)]
    assert line.pieces(4.5, 12.5) == []
    solid = G.MarkingLine(1.0, x_extent=(0.0, 10.0))
    assert solid.pieces(-5.0, 5.0) == [(0.0, 5.0)]


def test_bad_inputs():
    with pytest.raises(ExplorerError):
        G.fit_mask(np.zeros((2, 3, 4)), PROJ)
    with pytest.raises(ExplorerError):
        G.fit_ego_lane(np.zeros((5, 2)), np.ones(4))
    with pytest.raises(ExplorerError):
        G.GeometryConfig.from_json({"not_an_option": 1})
    cfg = G.GeometryConfig.from_json({"lane_width": [2.0, 6.0]})
    assert cfg.lane_width == (2.0, 6.0)
    assert G.GeometryConfig.from_json(cfg.to_json()) == cfg
