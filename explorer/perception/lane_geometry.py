"""Lane geometry: marking pixels -> ground plane -> ego-lane boundary lines -> (d, psi).

The second half of the lane pipeline (after the segmentation CNN), in numpy only:

1. **Inverse perspective mapping.** Marking pixels are back-projected onto the ground plane
   z = 0 with the scene's camera model (``explorer.scene.Camera``: intrinsics ``K``,
   extrinsics ``R, t``) posed at the vehicle state (0, 0, 0), so the ground points come out
   in the *vehicle frame*: origin at the state's reference point (the GEM's front axle
   centre), x forward, y to the left. The camera's mounting offset is part of that pose, so
   nothing else has to correct for it. The plane-to-image map is the homography
   ``H = K [r1 r2 t]``; its inverse is the IPM (the same as ``Camera.pixel_to_ground``).
2. **Grouping.** Lane boundaries on a straight road are parallel lines. The common direction
   is the angle that makes the points' perpendicular offsets most concentrated (a 1-D
   Hough search); the offsets' histogram then has one peak per painted line, and each peak's
   points form one boundary.
3. **Ego lane.** The boundaries nearest the vehicle on its left (offset > 0) and on its
   right (offset < 0) bound the lane that holds the vehicle.
4. **Line fit.** Each of the two boundaries gets its own degree-1 least-squares fit
   ``y = a x + c`` in the vehicle frame, with one round of outlier rejection, as the
   paper's LaneNet pipeline fits one degree-1 line per detected lane line; the two must be
   nearly parallel. A dashed boundary shows one or two short dashes, so its slope is the
   pipeline's main error (largest on the six-lane road, whose ego lane has two dashed
   boundaries). ``parallel=True`` instead fits every painted line found with one common
   slope (``y = a x + c_k``), which lets solid edge and centre lines pin the direction: a
   more precise back end (errors of about 1 cm and 0.05 deg on the test renders).
5. **Percept.** The lane centre line is the mean of the two lines, ``y = a x + c``:
   ``psi = atan(a)`` (lane direction relative to the heading) and ``d = c cos(psi)`` (the
   signed perpendicular distance from the vehicle to the centre line, > 0 when the centre is
   to the left). For a vehicle at (y, theta) in a lane centred on y = 0 this is exactly
   (d, psi) = (-y, -theta) = m*(x, y, theta).

Whenever a step cannot be done (too few marking points, only one side found, boundaries not
parallel, implausible lane width) the result is *flagged* (``flag = 1``, ``FLAG_NO_LANE``)
with NaN percepts; it never falls back to a made-up number.

The module also rasterises marking masks from known road geometry (``marking_mask``): the
training labels of the CNN and the synthetic masks of the tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from explorer.errors import ExplorerError

FLAG_OK = 0
FLAG_NO_LANE = 1  # explorer.samples.FLAGS[1]: "no lane or row found"

#: Why a fit was flagged (``LaneFit.reason``).
REASONS = (
    "ok",
    "too few marking points",
    "no boundary on the left",
    "no boundary on the right",
    "boundary too short",
    "boundaries not parallel",
    "implausible lane width",
)


@dataclass(frozen=True)
class GeometryConfig:
    """Parameters of grouping and fitting (metres and radians). Defaults suit the GEM road."""

    x_min: float = 3.0  # ground points used: this far ahead of the reference point...
    x_max: float = 22.0  # ...up to this far (far markings are few pixels wide)
    y_max: float = 12.0  # and at most this far to either side
    threshold: float = 0.5  # marking probability above which a pixel is a marking
    max_angle: float = 0.6  # direction search range |phi| (rad)
    angle_step: float = 0.004  # coarse direction step (rad), refined 10x finer
    bin_width: float = 0.05  # offset histogram bin (m)
    peak_window: float = 0.35  # half-width of one boundary's offset band (m)
    min_separation: float = 1.0  # peaks closer than this are one line (m)
    min_points: int = 10  # marking pixels a boundary needs
    min_span: float = 2.0  # extent along x a boundary needs (m)
    parallel: bool = False  # True: fit all lines found with one common slope
    max_residual: float = 0.25  # RMS off the parallel fit allowed per boundary (m)
    max_angle_gap: float = 0.08  # |atan a_left - atan a_right| allowed (parallel=False)
    lane_width: tuple[float, float] = (3.0, 5.5)  # plausible ego-lane widths (m)
    max_points: int = 6000  # subsample larger point sets (deterministically)

    def to_json(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}

    @classmethod
    def from_json(cls, data: dict[str, Any] | None) -> GeometryConfig:
        data = dict(data or {})
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ExplorerError(f"unknown lane geometry options {sorted(unknown)}")
        if "lane_width" in data:
            data["lane_width"] = tuple(float(v) for v in data["lane_width"])
        return cls(**data)


@dataclass(frozen=True)
class LaneFit:
    """The result of fitting the ego lane in one image.

    Attributes:
        d, psi: the percept (NaN when flagged).
        flag: ``FLAG_OK`` (0) or ``FLAG_NO_LANE`` (1).
        reason: one of ``REASONS``.
        left, right: ``(a, c)`` of the boundary lines ``y = a x + c`` (vehicle frame), or None.
        direction: the common direction found by the grouping (rad), or NaN.
        offsets: perpendicular offsets of all boundary peaks found (m, > 0 on the left).
    """

    d: float
    psi: float
    flag: int
    reason: str
    left: tuple[float, float] | None = None
    right: tuple[float, float] | None = None
    direction: float = math.nan
    offsets: tuple[float, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return self.flag == FLAG_OK


def _flagged(reason: str, **kw: Any) -> LaneFit:
    return LaneFit(math.nan, math.nan, FLAG_NO_LANE, reason, **kw)


# ---------------------------------------------------------------------- IPM
class GroundProjector:
    """Inverse perspective mapping for one camera mounted on the vehicle.

    Args:
        camera: an ``explorer.scene.Camera`` posed at the vehicle state (0, 0, 0), so that
            its world frame is the vehicle frame (``CameraSpec.at((0, 0, 0))``).

    ``ground(uv)`` maps pixels of that camera's image to ground points of the vehicle frame.
    """

    def __init__(self, camera: Any) -> None:
        K = np.asarray(camera.K, dtype=float)
        R = np.asarray(camera.R, dtype=float)
        t = np.asarray(camera.t, dtype=float).reshape(3)
        self.width = int(camera.width)
        self.height = int(camera.height)
        self.camera = camera
        # ground (X, Y, 0) -> pixel: K (R[:, 0] X + R[:, 1] Y + t)
        self.H = K @ np.column_stack([R[:, 0], R[:, 1], t])
        self.H_inv = np.linalg.inv(self.H)
        self.horizon_v = float(camera.horizon_row())

    @classmethod
    def for_spec(cls, spec: Any) -> GroundProjector:
        """From an ``explorer.scene.CameraSpec`` (posed at the vehicle origin)."""
        return cls(spec.at((0.0, 0.0, 0.0)))

    def ground(self, uv: npt.ArrayLike) -> np.ndarray:
        """Pixels ``(N, 2)`` (u, v) -> ground points ``(N, 2)`` (x, y); NaN above the horizon."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        homog = np.column_stack([uv, np.ones(len(uv))]) @ self.H_inv.T
        w = homog[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = homog[:, :2] / w[:, None]
        # points behind the camera (at or above the horizon) have w <= 0 for a camera
        # looking forward: s = 1/w is the ray's scale
        xy[~(w > 1e-12)] = np.nan
        return xy

    def image_of(self, xy: npt.ArrayLike) -> np.ndarray:
        """Ground points ``(N, 2)`` -> pixels ``(N, 2)`` (the forward map)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        homog = np.column_stack([xy, np.ones(len(xy))]) @ self.H.T
        with np.errstate(divide="ignore", invalid="ignore"):
            return homog[:, :2] / homog[:, 2:3]

    def birds_eye(
        self,
        image: np.ndarray,
        *,
        x_range: tuple[float, float] = (0.0, 30.0),
        y_range: tuple[float, float] = (-10.0, 10.0),
        resolution: float = 0.05,
    ) -> np.ndarray:
        """The bird's-eye view warp of an image (rows: x far to near; columns: y left to right).

        ``image`` must have this camera's size. ``resolution`` is metres per output pixel.
        """
        import cv2

        rows = round((x_range[1] - x_range[0]) / resolution)
        cols = round((y_range[1] - y_range[0]) / resolution)
        # output pixel (col, row) -> ground (x, y): x = x1 - row * res, y = y1 - col * res
        G = np.array(
            [[0.0, -resolution, x_range[1]], [-resolution, 0.0, y_range[1]], [0.0, 0.0, 1.0]]
        )
        M = self.H @ G  # output pixel -> image pixel
        return cv2.warpPerspective(
            image,
            M,
            (cols, rows),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
        )


# ---------------------------------------------------------------------- grouping + fit
def mask_points(
    prob: np.ndarray, threshold: float, scale: tuple[float, float] = (1.0, 1.0), top: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``(N, 2)`` (u, v) in the camera image and weights of a marking probability map.

    ``prob`` is ``(h, w)``; ``scale = (sx, sy)`` and ``top`` map its pixels to the camera
    image's, for maps computed on a resized region of interest (camera rows ``top`` and
    below): pixel centres ``u = (i + 0.5) sx - 0.5``, ``v = top + (j + 0.5) sy - 0.5``.
    """
    prob = np.asarray(prob)
    rows, cols = np.nonzero(prob > threshold)
    weights = prob[rows, cols].astype(float)
    u = (cols + 0.5) * scale[0] - 0.5
    v = top + (rows + 0.5) * scale[1] - 0.5
    return np.column_stack([u, v]), weights


def _offsets(xy: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Perpendicular offsets ``(len(phi), N)`` of points for line directions ``phi``."""
    return np.cos(phi)[:, None] * xy[None, :, 1] - np.sin(phi)[:, None] * xy[None, :, 0]


def _concentration(
    offsets: np.ndarray, w: np.ndarray, lo: float, bins: int, width: float
) -> np.ndarray:
    """Sum of squared weighted histogram counts per row of ``offsets`` (sharper = larger)."""
    k = np.clip(((offsets - lo) / width).astype(np.int64), 0, bins - 1)
    rows = np.arange(offsets.shape[0])[:, None] * bins
    hist = np.bincount(
        (k + rows).ravel(),
        weights=np.broadcast_to(w, offsets.shape).ravel(),
        minlength=offsets.shape[0] * bins,
    ).reshape(offsets.shape[0], bins)
    return (hist**2).sum(axis=1)


def find_direction(xy: np.ndarray, w: np.ndarray, config: GeometryConfig) -> float:
    """The common direction of the lines through ``xy`` (rad): coarse then fine search."""
    lo, hi = -config.y_max * 1.5 - 1.0, config.y_max * 1.5 + 1.0
    bins = math.ceil((hi - lo) / config.bin_width)
    phis = np.arange(-config.max_angle, config.max_angle + 1e-12, config.angle_step)
    score = _concentration(_offsets(xy, phis), w, lo, bins, config.bin_width)
    best = float(phis[int(np.argmax(score))])
    fine = best + np.linspace(-config.angle_step, config.angle_step, 21)
    # half-bin shifted histograms average out the bin-edge bias of the fine search
    s = _concentration(_offsets(xy, fine), w, lo, bins, config.bin_width) + _concentration(
        _offsets(xy, fine), w, lo - config.bin_width / 2, bins, config.bin_width
    )
    return float(fine[int(np.argmax(s))])


def find_peaks(offsets: np.ndarray, w: np.ndarray, config: GeometryConfig) -> list[float]:
    """Offsets of the painted lines: peaks of the smoothed weighted offset histogram."""
    width = config.bin_width
    lo = float(offsets.min()) - 1.0
    bins = math.ceil((float(offsets.max()) + 1.0 - lo) / width) + 1
    hist = np.bincount(((offsets - lo) / width).astype(np.int64), weights=w, minlength=bins)
    kernel = np.array([1.0, 2.0, 3.0, 2.0, 1.0]) / 9.0
    smooth = np.convolve(hist, kernel, mode="same")
    window = round(config.peak_window / width)
    separation = round(config.min_separation / width)
    # band mass of every bin: how many points one boundary centred there would hold
    csum = np.concatenate([[0.0], np.cumsum(hist)])
    idx = np.arange(bins)
    band = csum[np.minimum(idx + window + 1, bins)] - csum[np.maximum(idx - window, 0)]
    peaks: list[int] = []
    for i in np.argsort(-smooth, kind="stable"):
        if smooth[i] <= 0:
            break
        if band[i] < config.min_points:
            continue
        if all(abs(int(i) - p) >= separation for p in peaks):
            peaks.append(int(i))
    centres = []
    for p in sorted(peaks):
        a, b = max(p - window, 0), min(p + window + 1, bins)
        mass = hist[a:b]
        centres.append(lo + (float((mass * (idx[a:b] + 0.5)).sum() / mass.sum())) * width)
    return centres


def fit_line(xy: np.ndarray, w: np.ndarray) -> tuple[float, float, float]:
    """Weighted degree-1 fit ``y = a x + c``; returns ``(a, c, rms residual)``.

    One round of outlier rejection: points more than 3 RMS (and 5 cm) off the first fit are
    dropped and the line is fitted again.
    """

    def solve(m: np.ndarray) -> tuple[float, float]:
        x, y, ww = xy[m, 0], xy[m, 1], w[m]
        A = np.column_stack([x, np.ones_like(x)]) * np.sqrt(ww)[:, None]
        sol, *_ = np.linalg.lstsq(A, y * np.sqrt(ww), rcond=None)
        return float(sol[0]), float(sol[1])

    keep = np.ones(len(xy), dtype=bool)
    a, c = solve(keep)
    res = xy[:, 1] - (a * xy[:, 0] + c)
    rms = float(np.sqrt(np.average(res**2, weights=w)))
    keep = np.abs(res) <= max(3.0 * rms, 0.05)
    if keep.sum() >= 2 and not keep.all():
        a, c = solve(keep)
        res = xy[keep, 1] - (a * xy[keep, 0] + c)
        rms = float(np.sqrt(np.average(res**2, weights=w[keep])))
    return a, c, rms


def fit_parallel(
    groups: Sequence[tuple[np.ndarray, np.ndarray]],
) -> tuple[float, list[float], list[float]]:
    """Weighted fit of parallel lines ``y = a x + c_k``, one per group of points.

    Args:
        groups: ``(xy (n_k, 2), weights (n_k,))`` per line.
    Returns:
        ``(a, [c_k], [rms_k])``. One round of outlier rejection (points more than 3 RMS and
        5 cm off the first fit are dropped), as ``fit_line``.
    """
    xy = np.concatenate([g[0] for g in groups])
    w = np.concatenate([g[1] for g in groups])
    label = np.concatenate([np.full(len(g[0]), k) for k, g in enumerate(groups)])
    A = np.column_stack([xy[:, 0]] + [(label == k).astype(float) for k in range(len(groups))])

    def solve(m: np.ndarray) -> np.ndarray:
        sw = np.sqrt(w[m])[:, None]
        sol, *_ = np.linalg.lstsq(A[m] * sw, xy[m, 1] * sw[:, 0], rcond=None)
        return sol

    keep = np.ones(len(xy), dtype=bool)
    sol = solve(keep)
    res = xy[:, 1] - A @ sol
    rms = float(np.sqrt(np.average(res**2, weights=w)))
    trimmed = np.abs(res) <= max(3.0 * rms, 0.05)
    if not trimmed.all() and all((trimmed & (label == k)).sum() >= 2 for k in range(len(groups))):
        keep = trimmed
        sol = solve(keep)
        res = xy[:, 1] - A @ sol

    def group_rms(k: int) -> float:
        m = keep & (label == k)
        return float(np.sqrt(np.average(res[m] ** 2, weights=w[m]))) if m.any() else math.inf

    return float(sol[0]), [float(c) for c in sol[1:]], [group_rms(k) for k in range(len(groups))]


def fit_ego_lane(
    xy: npt.ArrayLike, weights: npt.ArrayLike | None = None, config: GeometryConfig | None = None
) -> LaneFit:
    """Group ground points into boundaries and fit the ego lane (module docstring, 2-5).

    Args:
        xy: ``(N, 2)`` marking points on the ground, vehicle frame (metres).
        weights: ``(N,)`` per-point weights (marking probabilities); default 1.
        config: grouping and fitting parameters.
    """
    config = config or GeometryConfig()
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    w = np.ones(len(xy)) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if w.shape[0] != xy.shape[0]:
        raise ExplorerError(f"{xy.shape[0]} points but {w.shape[0]} weights")
    keep = (
        np.isfinite(xy).all(axis=1)
        & (xy[:, 0] >= config.x_min)
        & (xy[:, 0] <= config.x_max)
        & (np.abs(xy[:, 1]) <= config.y_max)
        & (w > 0)
    )
    xy, w = xy[keep], w[keep]
    if len(xy) > config.max_points:  # deterministic thinning keeps the spatial spread
        step = len(xy) / config.max_points
        pick = (np.arange(config.max_points) * step).astype(np.int64)
        xy, w = xy[pick], w[pick]
    if len(xy) < 2 * config.min_points:
        return _flagged("too few marking points")
    phi = find_direction(xy, w, config)
    offsets = _offsets(xy, np.array([phi]))[0]
    peaks = find_peaks(offsets, w, config)
    left = [p for p in peaks if p > 0]
    right = [p for p in peaks if p < 0]
    info: dict[str, Any] = {"direction": phi, "offsets": tuple(peaks)}
    if not left:
        return _flagged("no boundary on the left", **info)
    if not right:
        return _flagged("no boundary on the right", **info)
    bands = []
    for centre in (min(left), max(right)):
        band = np.abs(offsets - centre) <= config.peak_window
        if band.sum() < config.min_points or np.ptp(xy[band, 0]) < config.min_span:
            return _flagged("boundary too short", **info)
        bands.append(band)
    # each boundary's own degree-1 line (reported, and checked for parallelism)
    lines = [fit_line(xy[b], w[b])[:2] for b in bands]
    info.update(left=lines[0], right=lines[1])
    if config.parallel:
        # every painted line found, at once: y = a x + c_k with one common slope a (the
        # solid edge and centre lines pin the direction when the ego lane's are dashed)
        groups = [(xy[b], w[b]) for b in bands]
        for centre in peaks:
            if centre in (min(left), max(right)):
                continue
            band = np.abs(offsets - centre) <= config.peak_window
            if band.sum() >= config.min_points:
                groups.append((xy[band], w[band]))
        a, cs, rms = fit_parallel(groups)
        c_l, c_r = cs[0], cs[1]
        if max(rms[:2]) > config.max_residual:
            return _flagged("boundaries not parallel", **info)
        info.update(left=(a, c_l), right=(a, c_r))
    else:
        (a_l, c_l), (a_r, c_r) = lines
        if abs(math.atan(a_l) - math.atan(a_r)) > config.max_angle_gap:
            return _flagged("boundaries not parallel", **info)
        a = 0.5 * (a_l + a_r)
    c = 0.5 * (c_l + c_r)
    psi = math.atan(a)
    width = (c_l - c_r) * math.cos(psi)
    if not config.lane_width[0] <= width <= config.lane_width[1]:
        return _flagged("implausible lane width", **info)
    return LaneFit(c * math.cos(psi), psi, FLAG_OK, "ok", **info)


def fit_mask(
    prob: np.ndarray,
    projector: GroundProjector,
    config: GeometryConfig | None = None,
    *,
    top: int = 0,
) -> LaneFit:
    """The ego-lane fit of one marking probability (or 0/1) map ``(h, w)``.

    The map covers camera rows ``top`` to the bottom, possibly resized (a network input
    cropped to the region below the horizon); its pixels are mapped to the camera's.
    """
    config = config or GeometryConfig()
    prob = np.asarray(prob)
    if prob.ndim != 2:
        raise ExplorerError(f"a marking map must be 2-D (h, w), not {prob.shape}")
    scale = (projector.width / prob.shape[1], (projector.height - top) / prob.shape[0])
    uv, w = mask_points(prob, config.threshold, scale, top)
    return fit_ego_lane(projector.ground(uv), w, config)


# ---------------------------------------------------------------------- labels
@dataclass(frozen=True)
class MarkingLine:
    """One painted line along the road (world frame): centred at ``y``, ``width`` wide.

    ``dash`` and ``gap`` (metres) make it dashed, starting with a dash at ``x = phase``;
    ``dash = 0`` is a solid line. The line runs over ``x_extent``.
    """

    y: float
    width: float = 0.2
    dash: float = 0.0
    gap: float = 0.0
    phase: float = 0.0
    x_extent: tuple[float, float] = (-50.0, 250.0)

    def pieces(self, x_lo: float, x_hi: float) -> list[tuple[float, float]]:
        """The painted x-intervals that overlap ``[x_lo, x_hi]``."""
        lo, hi = max(x_lo, self.x_extent[0]), min(x_hi, self.x_extent[1])
        if hi <= lo:
            return []
        if self.dash <= 0:
            return [(lo, hi)]
        period = self.dash + self.gap
        k0 = math.floor((lo - self.phase) / period)
        out = []
        k = k0
        while self.phase + k * period < hi:
            a = self.phase + k * period
            b = a + self.dash
            if b > lo:
                out.append((max(a, lo), min(b, hi)))
            k += 1
        return out


def marking_mask(
    camera: Any,
    lines: Sequence[MarkingLine],
    *,
    near: float = 0.5,
    far: float = 60.0,
    shape: tuple[int, int] | None = None,
    top: int = 0,
    supersample: int = 4,
) -> np.ndarray:
    """A 0/1 ``uint8`` mask of the painted lines, rasterised from geometry.

    Each painted piece (a ground rectangle) between ``near`` and ``far`` metres ahead of the
    camera is projected with ``camera`` (an ``explorer.scene.Camera`` posed at the state) and
    filled with ``cv2.fillPoly`` (a plane rectangle maps to a quadrilateral, so this is
    exact up to rasterisation). ``shape = (h, w)`` rasterises at another resolution than the
    camera's (same field of view) and ``top`` keeps only camera rows ``top`` and below (the
    network's region of interest, resized to ``shape``); ``supersample`` draws at a finer
    grid first, so that a pixel is marked when at least half of it is covered.
    """
    import cv2

    height, width = (camera.height - top, camera.width) if shape is None else shape
    sx, sy = width / camera.width, height / (camera.height - top)
    ss = max(1, int(supersample))
    canvas = np.zeros((height * ss, width * ss), dtype=np.uint8)
    R = np.asarray(camera.R)
    forward = R[2]  # optical axis in the world
    pos = np.asarray(camera.position)
    heading = np.array([forward[0], forward[1]])
    heading /= np.linalg.norm(heading)
    c, s = heading
    polys = []
    for line in lines:
        # forward distance along the heading of the point (X, line.y): (X - px) c + (y - py) s
        base = (line.y - pos[1]) * s
        if c <= 1e-6:
            continue
        x_lo = pos[0] + (near - base) / c - line.width
        x_hi = pos[0] + (far - base) / c + line.width
        for a, b in line.pieces(x_lo, x_hi):
            corners = np.array(
                [
                    [a, line.y - line.width / 2, 0.0],
                    [b, line.y - line.width / 2, 0.0],
                    [b, line.y + line.width / 2, 0.0],
                    [a, line.y + line.width / 2, 0.0],
                ]
            )
            depth = camera.to_camera(corners)[:, 2]
            if (depth <= 0.05).any():
                continue
            uv = camera.project(corners)
            # pixel centre (u, v) of the camera -> canvas coordinates (supersampled, scaled)
            px = ((uv - np.array([0.0, top]) + 0.5) * np.array([sx, sy]) * ss) - 0.5
            polys.append(np.round(px * 16).astype(np.int32))
    if polys:
        cv2.fillPoly(canvas, polys, 1, lineType=cv2.LINE_8, shift=4)
    if ss == 1:
        return canvas
    small = cv2.resize(canvas.astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)
    return (small >= 0.5).astype(np.uint8)
