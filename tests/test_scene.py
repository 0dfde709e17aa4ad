"""Scenes: camera model against the renderer, environment spaces, determinism, variety."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from explorer.errors import ExplorerError
from explorer.scene import CameraSpec, EnvironmentSpace, Scene, load_scene, load_spec

GEM_SIZE = (256, 128)
AGBOT_SIZE = (96, 96)


# ---------------------------------------------------------------------- camera model
def _squares_scene(camera, client, count=16):
    """Small squares facing ``camera`` at seeded points in front of it (their centres)."""
    import pybullet as p

    rng = np.random.default_rng(4)
    points = []
    for _ in range(count):
        d, a, z = rng.uniform(3, 8), rng.uniform(-0.4, 0.4), rng.uniform(0.0, 2.0)
        centre = camera.position + d * np.array([math.cos(0.2 + a), math.sin(0.2 + a), 0])
        centre[2] = z
        points.append(centre)
        # a square facing the camera, 0.2 m wide
        normal = camera.position - centre
        normal[2] = 0
        normal /= np.linalg.norm(normal)
        side = np.array([-normal[1], normal[0], 0.0]) * 0.1
        up = np.array([0, 0, 0.1])
        verts = [centre - side - up, centre + side - up, centre + side + up, centre - side + up]
        shape = p.createVisualShape(
            p.GEOM_MESH,
            vertices=[list(v) for v in verts],
            indices=[0, 1, 2, 0, 2, 3, 0, 2, 1, 0, 3, 2],
            normals=[list(normal)] * 4,
            uvs=[[0, 0]] * 4,
            physicsClientId=client,
        )
        p.createMultiBody(baseVisualShapeIndex=shape, physicsClientId=client)
    return np.array(points)


def _square_errors(coverage, camera, points):
    """(u, v) of each square's coverage centroid minus its projected centre, pixels."""
    predicted = camera.project(points)
    vv, uu = np.mgrid[0 : camera.height, 0 : camera.width]
    errors = []
    for body, (u, v) in enumerate(predicted):
        w = coverage[body]
        if w.sum() < 4 or not camera.in_image([[u, v]], margin=3)[0]:
            continue
        errors.append([(uu * w).sum() / w.sum() - u, (vv * w).sum() / w.sum() - v])
    return np.array(errors)


SQUARES_CAMERA = CameraSpec(width=160, height=96, hfov_deg=75.0, mount_height=1.2, forward=0.5,
                            pitch_deg=8.0, near=0.05, far=100.0)


def _segmentation(spec, camera, client, **projection):
    import pybullet as p

    rows = projection.get("rows") or (0, spec.height)
    _, _, _, _, seg = p.getCameraImage(
        spec.width, rows[1] - rows[0], camera.view_matrix(), camera.projection_matrix(**projection),
        renderer=p.ER_TINY_RENDERER, shadow=0, physicsClientId=client)
    return np.asarray(seg).reshape(rows[1] - rows[0], spec.width)


def test_camera_projection_matches_tinyrenderer():
    """Small squares at known points land where ``Camera.project`` says (sub-pixel)."""
    import pybullet as p

    camera = SQUARES_CAMERA.at((1.0, 0.3, 0.2))
    client = p.connect(p.DIRECT)
    try:
        points = _squares_scene(camera, client)
        seg = _segmentation(SQUARES_CAMERA, camera, client)
    finally:
        p.disconnect(client)
    errors = _square_errors([(seg == b).astype(float) for b in range(len(points))], camera, points)
    assert len(errors) >= 8
    assert np.abs(errors).max() < 0.75
    assert np.abs(errors.mean(axis=0)).max() < 0.3


def test_supersampled_band_lines_up_with_the_image():
    """A band drawn at 2x with ``shift`` and area-averaged puts every square where the
    1x camera projects it (without the half-pixel shift it is a quarter pixel off)."""
    import cv2
    import pybullet as p

    spec, f = SQUARES_CAMERA, 2
    camera, big = spec.at((1.0, 0.3, 0.2)), spec.resized(spec.width * f, spec.height * f)
    client = p.connect(p.DIRECT)
    try:
        points = _squares_scene(camera, client)
        segs = {shift: _segmentation(big, big.at((1.0, 0.3, 0.2)), client, rows=(0, big.height),
                                     shift=shift) for shift in [(0.5, -0.5), (0.0, 0.0)]}
    finally:
        p.disconnect(client)
    mean_error = {}
    for shift, seg in segs.items():
        coverage = [cv2.resize((seg == b).astype(np.float32), (spec.width, spec.height),
                               interpolation=cv2.INTER_AREA) for b in range(len(points))]
        errors = _square_errors(coverage, camera, points)
        assert len(errors) >= 8
        mean_error[shift] = np.abs(errors.mean(axis=0))
    assert mean_error[(0.5, -0.5)].max() < 0.1
    assert mean_error[(0.0, 0.0)].max() > 0.2  # the test can tell the two apart


def test_camera_geometry():
    spec = load_spec("gem").camera
    assert spec.width == 512 and spec.height == 256 and spec.hfov_deg == 90.0
    assert spec.fx == pytest.approx(256.0)
    camera = spec.at((3.0, -0.5, 0.1))
    # the camera sits 1.30 m ahead of the state along its heading, 1.78 m up
    assert camera.position == pytest.approx(
        [3.0 + 1.3 * math.cos(0.1), -0.5 + 1.3 * math.sin(0.1), 1.78]
    )
    # ground points -> pixels -> ground points
    pts = np.array([[10.0, 1.0, 0.0], [9.0, -2.0, 0.0], [25.0, 0.5, 0.0]])
    uv = camera.project(pts)
    assert camera.in_image(uv).all()
    np.testing.assert_allclose(camera.pixel_to_ground(uv), pts, atol=1e-9)
    # a point far ahead on the ground is just below the horizon row
    far = camera.project([[3.0 + 1e5 * math.cos(0.1), 1e5 * math.sin(0.1), 0.0]])
    assert far[0, 1] == pytest.approx(camera.horizon_row(), abs=0.1)
    # behind the camera: NaN
    assert np.isnan(camera.project([[-10.0, 0.0, 0.0]])).all()
    # the lanes fill the lower image: the horizon is in the upper third
    assert 0 < camera.horizon_row() < spec.height / 3
    assert spec.resized(256, 128).fx == pytest.approx(128.0)


# ---------------------------------------------------------------------- environment space
def test_environment_spaces():
    gem = load_spec("gem").space
    assert gem.names == ("road", "light")
    assert gem.labels() == [
        f"road={r},light={li}" for r in ("2lane", "4lane", "6lane") for li in ("day", "dawn")
    ]
    assert gem.probability("road=2lane,light=day") == pytest.approx(1 / 6)
    agbot = load_spec("agbot").space
    assert agbot.labels() == [f"field={f}" for f in ("baby", "small", "adult", "early", "late")]
    two = gem.restrict("road=2lane")
    assert two.labels() == ["road=2lane,light=day", "road=2lane,light=dawn"]
    rng = np.random.default_rng(0)
    draws = [two.sample(rng) for _ in range(400)]
    assert set(draws) == set(two.labels())
    assert 150 < draws.count("road=2lane,light=day") < 250
    both = gem.restrict(["road=2lane|6lane", "light=dawn"])
    assert both.labels() == ["road=2lane,light=dawn", "road=6lane,light=dawn"]
    for bad in ["road=8lane", "weather=rain", "road"]:
        with pytest.raises(ExplorerError):
            gem.restrict(bad)
    with pytest.raises(ExplorerError, match="known values"):
        gem.parse("road=8lane,light=day")
    with pytest.raises(ExplorerError, match="exactly"):
        gem.parse("road=2lane")


def test_weights_and_bad_spaces():
    space = EnvironmentSpace.from_json(
        "x", {"a": {"values": {"p": {}, "q": {}}, "weights": {"p": 3, "q": 1}}}
    )
    assert space.probability("a=p") == pytest.approx(0.75)
    for bad in [
        {},
        {"a": {"values": {}}},
        {"a": {"values": {"p": {}}, "weights": {"z": 1}}},
        {"a": {"values": {"p": {}}, "weights": {"p": -1}}},
    ]:
        with pytest.raises(ExplorerError):
            EnvironmentSpace.from_json("x", bad)


def test_unknown_system_scene():
    with pytest.raises(ExplorerError, match="no scene"):
        load_spec("tractor")


# ---------------------------------------------------------------------- rendering
def test_render_is_deterministic_and_seed_jitters():
    scene = load_scene("gem", GEM_SIZE)
    state, env = (7.0, 0.4, -0.1), "road=2lane,light=day"
    a = scene.render(state, env, seed=11)
    assert a.shape == (128, 256, 3) and a.dtype == np.uint8
    assert np.array_equal(a, scene.render(state, env, seed=11))
    # other renders in between do not change it (lighting passed on every call)
    scene.render(state, "road=6lane,light=dawn", seed=3)
    assert np.array_equal(a, scene.render(state, env, seed=11))
    # a fresh Scene object gives the same pixels
    assert np.array_equal(a, Scene("gem", GEM_SIZE).render(state, env, seed=11))
    # the seed only jitters the lighting a little
    b = scene.render(state, env, seed=12)
    assert not np.array_equal(a, b)
    assert np.abs(a.astype(int) - b.astype(int)).mean() < 12
    # the sky is filled: no pure-white background left in the top row
    assert (a[0] != 255).any(axis=-1).all()
    with pytest.raises(ExplorerError):
        scene.render(state, "road=8lane,light=day")


def _mean_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(int) - b.astype(int)).mean())


@pytest.mark.parametrize(
    "system, size, state",
    [
        ("gem", GEM_SIZE, (5.0, 0.2, 0.05)),
        ("agbot", AGBOT_SIZE, (1.0, 0.05, 0.1)),
    ],
)
def test_every_environment_value_changes_the_image(system, size, state):
    scene = load_scene(system, size)
    space = scene.space
    images = {label: scene.render(state, label, seed=5) for label in space.labels()}
    for param in space.parameters:
        for label, image in images.items():
            values = space.parse(label)
            for other in param.values:
                if other == values[param.name]:
                    continue
                changed = space.format({**values, param.name: other})
                assert _mean_diff(image, images[changed]) > 2.0, (label, changed)


def test_adding_a_value_in_one_place(tmp_path, monkeypatch):
    """A user adds ``road=wet`` to a copy of the scene file; nothing else changes."""
    spec = json.loads(load_spec("gem").path.read_text())
    spec["environment"]["road"]["values"]["2lane_wet"] = {
        "world": {
            "lanes": [4.2, 4.4],
            "ego_lane": 0,
            "centre_line": None,
            "asphalt": {"texture": {"colour": [0.16, 0.16, 0.18], "blotch": 0.2}},
        }
    }
    (tmp_path / "gem.json").write_text(json.dumps(spec))
    monkeypatch.setenv("EXPLORER_SCENES", str(tmp_path))
    scene = Scene("gem", GEM_SIZE)
    assert "road=2lane_wet,light=day" in scene.space.labels()
    wet = scene.render((5.0, 0.0, 0.0), "road=2lane_wet,light=day")
    dry = scene.render((5.0, 0.0, 0.0), "road=2lane,light=day")
    assert wet.mean() < dry.mean() - 3


def test_scene_geometry():
    gem = load_scene("gem")
    for road in ("2lane", "4lane", "6lane"):
        g = gem.geometry(f"road={road},light=day")
        b = g["lane_boundaries"]
        ego = g["ego_lane"]
        assert b[ego] == pytest.approx(-b[ego + 1])  # the ego lane is centred on y = 0
        assert 4.0 <= b[ego + 1] - b[ego] <= 4.4
        assert g["marking_kinds"][0] == g["marking_kinds"][-1] == "edge"
    assert len(gem.geometry("road=6lane,light=day")["lane_boundaries"]) == 7
    rows = load_scene("agbot").geometry("field=baby")["rows"]
    assert rows[len(rows) // 2 - 1] == pytest.approx(-0.38)
    assert rows[len(rows) // 2] == pytest.approx(0.38)


def test_rendering_prints_no_pybullet_banner():
    """pybullet announces its build time on import; a render in a fresh process prints
    nothing of it (else one `explorer data` prints a banner per worker, and notebooks show red
    stderr boxes)."""
    import subprocess
    import sys

    code = ("from explorer.scene import load_scene\n"
            "scene = load_scene('agbot')\n"
            "image = scene.render((0.0, 0.0, 0.0), scene.space.labels()[0], 0)\n"
            "print('rendered', image.shape)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=300, check=True)
    assert "rendered" in result.stdout
    assert "pybullet build time" not in result.stdout + result.stderr


def test_a_projection_of_some_rows_renders_those_rows():
    """``projection_matrix(rows=(top, bottom))`` renders rows [top, bottom) of the full
    image: the same pixels to within the rasteriser's rounding."""
    import pybullet as p

    scene = load_scene("gem", GEM_SIZE)
    env = scene.space.labels()[0]
    camera = scene.camera((3.0, 0.4, 0.1), env)
    client, light = scene.world(env).client, scene.light(env, 5)

    def grab(height, projection):
        rgba = p.getCameraImage(camera.width, height, viewMatrix=camera.view_matrix(),
                                projectionMatrix=projection, renderer=p.ER_TINY_RENDERER,
                                flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=client,
                                **light)[2]
        return np.asarray(rgba, dtype=np.int16).reshape(height, camera.width, 4)[..., :3]

    full = grab(camera.height, camera.projection_matrix())
    assert camera.projection_matrix((0, camera.height)) == pytest.approx(
        camera.projection_matrix())
    for top, bottom in ((32, 128), (40, 72)):
        part = grab(bottom - top, camera.projection_matrix((top, bottom)))
        differ = (np.abs(part - full[top:bottom]).max(axis=2) > 0).mean()
        assert differ < 0.01, (top, bottom, differ)
    with pytest.raises(ExplorerError, match="rows"):
        camera.projection_matrix((100, 200))


def test_supersample_draws_its_rows_at_twice_the_size(tmp_path, monkeypatch):
    """``render.supersample`` (a user's 256x128 GEM scene with its far rows at 2x): rows
    32-55 are the area average of a 2x render (sky filled at 2x), the other rows one call
    at the image's size; ``bands`` scales the rows with the image size."""
    import cv2

    from explorer.scene._scene import fill_sky

    assert Scene("agbot").bands() == [(0, 224, 1)]  # without the option: one call

    shipped = load_spec("gem").path.read_text()
    for bad, message in [({"rows": [40, 30]}, "must lie inside"),
                         ({"rows": [0, 56], "factor": 0}, "must lie inside"),
                         ({"factor": 2}, "must be")]:
        spec_json = json.loads(shipped)
        spec_json["render"]["supersample"] = bad
        (tmp_path / "gem.json").write_text(json.dumps(spec_json))
        monkeypatch.setenv("EXPLORER_SCENES", str(tmp_path))
        with pytest.raises(ExplorerError, match=message):
            load_spec("gem")
    spec_json = json.loads(shipped)
    spec_json["camera"].update(width=256, height=128)
    spec_json["render"]["supersample"] = {"rows": [32, 56], "factor": 2}
    (tmp_path / "gem.json").write_text(json.dumps(spec_json))
    monkeypatch.setenv("EXPLORER_SCENES", str(tmp_path))
    scene = Scene("gem")
    assert scene.bands() == [(0, 32, 1), (32, 56, 2), (56, 128, 1)]
    assert Scene("gem", (512, 256)).bands() == [(0, 64, 1), (64, 112, 2), (112, 256, 1)]
    state, env, seed = (5.0, 0.3, 0.05), "road=2lane,light=dawn", 11
    image = scene.render(state, env, seed)
    spec = scene.camera_spec(env)
    big = spec.resized(2 * spec.width, 2 * spec.height)

    def draw(camera_spec, rows, shift=(0.0, 0.0)):
        camera = camera_spec.at(scene.render_state(state))
        rgba, depth, _ = scene.world(env).render(camera, scene.light(env, seed), rows=rows,
                                                 shift=shift)
        return rgba, depth >= 1.0

    near = fill_sky(*draw(spec, (56, 128)), scene.sky(env)[56:128].copy())
    np.testing.assert_array_equal(image[56:], near)
    far = fill_sky(*draw(big, (64, 112), (0.5, -0.5)), scene.sky(env, 2)[64:112].copy())
    np.testing.assert_array_equal(
        image[32:56], cv2.resize(far, (spec.width, 24), interpolation=cv2.INTER_AREA))
    assert image[32:56].std() > 10  # a picture, not an empty band
