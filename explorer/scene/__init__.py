"""PyBullet scenes for the case studies: worlds, cameras and environment spaces.

A *scene* (``scenes/<system>.json``) describes a system's world (a road for ``gem``, a crop
field for ``agbot``), its camera, and its environment parameter space. ``load_scene(system)``
builds nothing until the first render; each environment value's world is built once per
process and reused for every image (the camera moves, the world stays).

    >>> from explorer.scene import load_scene
    >>> scene = load_scene("gem")
    >>> image = scene.render([5.0, 0.3, 0.05], "road=2lane,light=day")   # (256, 512, 3) uint8
    >>> cam = scene.camera([5.0, 0.3, 0.05])
    >>> cam.project([[10.0, 2.1, 0.0]])                                 # pixel (u, v)

Frames: world x along the road or row, y to the left, z up; the lane (row) centre line is
y = 0. Pixels follow OpenCV: u right, v down, pixel (i, j) centred at (u, v) = (i, j).

Importing this package does not import pybullet; rendering does.
"""

from explorer.scene._camera import Camera as Camera
from explorer.scene._camera import CameraSpec as CameraSpec
from explorer.scene._environment import EnvironmentSpace as EnvironmentSpace
from explorer.scene._environment import Parameter as Parameter
from explorer.scene._environment import env_matches as env_matches
from explorer.scene._environment import format_env as format_env
from explorer.scene._environment import parse_env as parse_env
from explorer.scene._environment import parse_selection as parse_selection
from explorer.scene._road import lane_boundaries as lane_boundaries
from explorer.scene._road import marking_kinds as marking_kinds
from explorer.scene._scene import Scene as Scene
from explorer.scene._scene import close_worlds as close_worlds
from explorer.scene._scene import load_scene as load_scene
from explorer.scene._scene import render_sample as render_sample
from explorer.scene._spec import SceneSpec as SceneSpec
from explorer.scene._spec import load_spec as load_spec
from explorer.scene._spec import scenes_dir as scenes_dir
