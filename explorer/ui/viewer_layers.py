"""The 3D viewer's layers of one cell: the sample poses, the camera frustum with the
selected image, the closed-loop trajectories and the cell's outline on the partition map.

``CellLayers`` is a part of ``Viewer3D`` (``viewer3d``). A layer's scene node is updated in
place from cell to cell, never removed and added again (a new node costs the browser a
mount, a material and frames); a layer the current cell has nothing for is hidden.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from explorer.ui.images import camera_wxyz
from explorer.ui.viewer_world import COLOURS, box_mesh, map_cell_outline, path_segments, yaw_wxyz


class CellLayers:
    """The per-cell scene of a ``Viewer3D``: it reads the viewer's ``server``, ``system``,
    ``explorer``, ``look`` and ``_lock``, its controls (``_md``, ``_sample``, ``_time``,
    ``_toggles``, ``_image``, ``_heatmap``, ``_cell_dropdown``) and their text
    (``_markdown``, ``_show_heatmap``); it keeps ``view`` (the cell shown), ``_layers`` (key
    -> scene node) and ``_empty`` (the keys hidden for want of content)."""

    def _apply_visibility(self) -> None:
        for key, handle in self._layers.items():
            toggle = self._toggles.get(key.split(":")[0])
            if toggle is not None or key in self._empty:
                handle.visible = key not in self._empty and (toggle is None or bool(toggle.value))

    def shown(self, key: str) -> bool:
        """Whether layer ``key`` ("poses", "frustum", "perfect:lines", ...) is drawn."""
        handle = self._layers.get(key)
        return handle is not None and key not in self._empty and bool(handle.visible)

    def show_numbers(self, view: Any) -> None:
        """Draw what ``view`` has before its images: poses, numbers, heatmap, partition map
        (the previous cell's frustum goes)."""
        if self._closed:
            return
        with self._lock:
            self._show_cell(view)
            with self.server.atomic():
                self._show_frustum(view)
            self._early = view

    def show(self, view: Any) -> None:
        """Draw ``view`` (a ``CellView``): poses, frustum, trajectories, the numbers."""
        if self._closed:
            return
        with self._lock:
            early, self._early = self._early, None
            if early is not None and early is self.view and early.index == view.index:
                self.view = view  # the cell is drawn: add its images (and sync trajectories)
                with self.server.atomic():
                    self._show_trajectories(view)
            else:
                self._show_cell(view)
            with self.server.atomic():
                self._show_frustum(view)
            n = len(view.images)
            self._sample.disabled = n <= 1
            self._sample.max = max(2, n)
            if int(self._sample.value) != view.selected_image + 1:
                self._sample.value = view.selected_image + 1

    def _show_cell(self, view: Any) -> None:
        """Everything of ``view`` but its images (caller holds the lock): the text first,
        sent on its own, then the scene. In the browser a scene change costs frames (in
        software WebGL about half a second each), and text sent with it waited for them."""
        self.view = view
        with self.server.atomic():
            self._show_text(view)
            if self._cell_dropdown is not None:
                value = ",".join(str(k) for k in view.index)
                if self._cell_dropdown.value != value:
                    self._cell_dropdown.value = value
        self.server.flush()
        with self.server.atomic():
            self._show_poses(view)
            self._show_trajectories(view, text=False)
            if self.explorer is not None:
                if self._heatmap is not None:
                    self._show_heatmap(view)
                self._show_map_cell(view)

    def show_trajectories(self, view: Any) -> None:
        """Redraw only the trajectories (and the numbers) of ``view``."""
        if self._closed or view is not self.view:
            return
        with self._lock, self.server.atomic():
            self._show_trajectories(view)

    def _show_trajectories(self, view: Any, text: bool = True) -> None:
        look = self.look
        for mode in ("perfect", "cnn", "worst_case"):
            key = f"{mode}:lines"
            t = view.trajectories.get(mode)
            if t is None:
                self._empty.add(key)
                continue
            lift = look.lift
            upto = 1 + max(1, round(float(self._time.value) / self._dt()))  # the time slider
            paths = [p[:upto] for p in t.states]
            segments = np.concatenate(
                [path_segments(p, lift + 0.01 * k) for k, p in enumerate(paths)]
            )
            unsafe = self.system.is_unsafe(np.concatenate([p[1:] for p in paths]))
            colours = np.tile(np.array(COLOURS[mode], np.uint8), (len(segments), 2, 1))
            colours[unsafe] = COLOURS["unsafe"]
            self._put_lines(key, f"/cell/trajectories/{mode}", segments, colours, look.line)
        if text:
            self._show_text(view)
        self._apply_visibility()

    def _put_lines(self, key: str, name: str, segments: np.ndarray, colours: Any,
                   thickness: float) -> None:
        """Show line segments in layer ``key``: its node's points and colours updated in
        place when their shapes stay, else a new node."""
        handle = self._layers.get(key)
        self._empty.discard(key)
        if handle is not None and handle.points.shape == segments.shape and (
                np.shape(colours) == np.shape(handle.colors)):
            handle.points, handle.colors = segments, colours
            return
        if handle is not None:
            handle.remove()
        self._layers[key] = self.server.scene.add_line_segments(
            name, segments, colours, thickness=thickness)

    def _show_poses(self, view: Any) -> None:
        scene = self.server.scene
        name = self.explorer.test_set if self.explorer is not None else None
        samples = view.precision.get(name) if name else None
        if samples is None:
            samples = next((s for s in view.precision.values() if s.n), None)
        table = (
            self.explorer.test_sets.get(samples.name)
            if samples is not None and self.explorer is not None
            else None
        )
        if samples is None or table is None or samples.n == 0:
            self._empty.add("poses")
            self._apply_visibility()
            return
        states = table.states(samples.rows)
        body, back = self.look.body, self.look.back
        v, f = box_mesh(*body)
        c, s = np.cos(states[:, 2]), np.sin(states[:, 2])
        pos = np.column_stack(
            [
                states[:, 0] - back * c,
                states[:, 1] - back * s,
                np.full(len(states), body[2] / 2 + 0.02),
            ]
        ).astype(np.float32)
        if view.meaning().kind in ("no_ball", "outside_invariant"):  # neutral, not "outside"
            colours = np.tile(np.array(COLOURS["no_ball"], np.uint8), (len(states), 1))
        else:
            colours = np.where(samples.inside[:, None], np.array(COLOURS["inside"]),
                               np.array(COLOURS["outside"])).astype(np.uint8)
        wxyz = yaw_wxyz(states[:, 2])
        handle = self._layers.get("poses")
        self._empty.discard("poses")
        if handle is not None and handle.batched_positions.shape == pos.shape:
            handle.batched_positions, handle.batched_wxyzs = pos, wxyz
            handle.batched_colors = colours
            return
        if handle is not None:
            handle.remove()
        self._layers["poses"] = scene.add_batched_meshes_simple(
            "/cell/poses",
            v,
            f,
            wxyz,
            pos,
            batched_colors=colours,
            opacity=0.85,
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )

    def _show_frustum(self, view: Any) -> None:
        scene = self.server.scene
        handle = self._layers.get("frustum")
        if not view.images:
            self._image.image = np.zeros((8, 16, 3), np.uint8)
            if handle is not None:
                handle.visible = False
            return
        item = view.images[min(view.selected_image, len(view.images) - 1)]
        image = item.image
        step = max(1, image.shape[1] // 256)
        small = np.ascontiguousarray(image[::step, ::step])
        self._image.image = small
        camera = item.camera
        if camera is None:
            if handle is not None:
                handle.visible = False
            return
        spec = camera.spec
        vfov = 2.0 * math.atan((spec.height / 2.0) / spec.fx)
        scale = self.look.frustum
        if handle is not None:  # moved and re-textured in place
            handle.fov, handle.aspect = vfov, spec.width / spec.height
            handle.image = small
            handle.wxyz = camera_wxyz(camera)
            handle.position = tuple(float(v) for v in camera.position)
            handle.visible = True
            return
        self._layers["frustum"] = scene.add_camera_frustum(
            "/cell/camera",
            fov=vfov,
            aspect=spec.width / spec.height,
            scale=scale,
            image=small,
            format="jpeg",
            jpeg_quality=80,
            wxyz=camera_wxyz(camera),
            position=tuple(float(v) for v in camera.position),
            color=(230, 0, 126),
            thickness=self.look.frustum_line,
        )

    def _show_map_cell(self, view: Any) -> None:
        outline, colours = map_cell_outline(self.explorer.abstraction, view.cell, self.look)
        self._put_lines("map_cell", "/map/cell", outline, colours, self.look.line)
