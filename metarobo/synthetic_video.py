"""Synthetic videos of simulated motion with markers, for testing tracking and calibration.

Frames are drawn ``supersample`` times larger (sub-pixel positions through OpenCV's fixed-point
``shift``) and reduced by area averaging, so every edge is anti-aliased by its true coverage:
blocks are grey polygons on a dark background, markers are coloured discs or ArUco tags. The
video is written losslessly (HuffYUV in .avi) so that only the chosen sensor noise (Gaussian, in
8-bit counts) separates the frames from the ground truth.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from metarobo.errors import ConfigError
from metarobo.tracking import ARUCO_DICTIONARIES, Camera

__all__ = ["render_trajectory", "render_video"]

_SHIFT = 4  # OpenCV fixed-point bits: 1/16 of a (supersampled) pixel
#: highest frame rate (Hz) the AVI writer stores without dropping frames
MAX_FPS = 1000.0


def _fixed(px: np.ndarray) -> np.ndarray:
    """Pixel coordinates -> OpenCV fixed point (``_SHIFT`` fractional bits)."""
    return np.round(np.asarray(px) * (1 << _SHIFT)).astype(np.int32)


def _bgr(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    return int(rgb[2]), int(rgb[1]), int(rgb[0])


def render_video(
    path: str | Path,
    markers_mm: np.ndarray,
    camera: Camera,
    fps: float,
    marker_size_mm: float,
    kind: str = "color",
    color: tuple[int, int, int] = (255, 0, 0),
    polygons_mm: np.ndarray | None = None,
    angles_rad: np.ndarray | None = None,
    visible: np.ndarray | None = None,
    aruco_dictionary: str = "DICT_4X4_50",
    noise_dn: float = 0.0,
    supersample: int = 4,
    background: tuple[int, int, int] = (25, 25, 25),
    block_color: tuple[int, int, int] = (170, 170, 170),
    seed: int = 0,
) -> Path:
    """Write a lossless video of markers moving along ``markers_mm`` (n_frames, n_markers, 2) mm.

    Args:
        camera: view (mm per pixel, size, origin); see :class:`~metarobo.tracking.Camera`.
        marker_size_mm: disc diameter (``kind="color"``) or ArUco tag side (``kind="aruco"``, tag k has id k).
        polygons_mm: optional blocks (n_frames, n_blocks, 4, 2) mm drawn under the markers.
        angles_rad: tag rotation (n_frames, n_markers) rad for ArUco tags (default 0).
        visible: (n_frames, n_markers) bool; hidden markers are not drawn (occlusion, for tests).
        noise_dn: standard deviation of Gaussian pixel noise, 8-bit counts.
    """
    if not 0 < fps <= MAX_FPS:
        raise ConfigError(f"fps must be in (0, {MAX_FPS:g}] (OpenCV's AVI writer drops frames above), got {fps:g}")
    pts = np.asarray(markers_mm, float)
    n_frames, n_markers = pts.shape[:2]
    visible = np.ones((n_frames, n_markers), bool) if visible is None else np.asarray(visible, bool)
    angles = np.zeros((n_frames, n_markers)) if angles_rad is None else np.asarray(angles_rad, float)
    k = int(supersample)
    hi = Camera(camera.mm_per_px / k, camera.width_px * k, camera.height_px * k, camera.origin_mm)
    # the hi-res pixel grid's centres sit k/2 - 1/2 pixels from the low-res ones' after area reduction
    offset = (k - 1) / 2
    shifted = Camera(hi.mm_per_px, hi.width_px, hi.height_px, (camera.origin_mm[0] - offset * hi.mm_per_px, camera.origin_mm[1] - offset * hi.mm_per_px))
    tags = []
    if kind == "aruco":
        if aruco_dictionary not in ARUCO_DICTIONARIES:
            raise ConfigError(f"unknown ArUco dictionary {aruco_dictionary!r}; use one of {sorted(ARUCO_DICTIONARIES)}")
        dictionary = cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARIES[aruco_dictionary])
        tags = [cv2.aruco.generateImageMarker(dictionary, i, 240, borderBits=1) for i in range(n_markers)]
    elif kind != "color":
        raise ConfigError(f"unknown marker kind {kind!r}; use color or aruco")
    path = Path(path)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"HFYU"), float(fps), (camera.width_px, camera.height_px))
    if not writer.isOpened():
        raise ConfigError(f"cannot write video {path} (the HuffYUV codec needs an .avi name)")
    rng = np.random.default_rng(seed)
    radius_hi = 0.5 * marker_size_mm / hi.mm_per_px
    blank = np.empty((hi.height_px, hi.width_px, 3), np.uint8)
    blank[:] = _bgr(background)
    for f in tqdm(range(n_frames), desc="rendering video", unit="frame", leave=False):
        img = blank.copy()
        if polygons_mm is not None:
            polys = _fixed(shifted.to_px(polygons_mm[f]))
            cv2.fillPoly(img, list(polys), _bgr(block_color), cv2.LINE_AA, shift=_SHIFT)
        for m in range(n_markers):
            if not visible[f, m]:
                continue
            centre = shifted.to_px(pts[f, m])
            if kind == "color":
                _paint_disc(img, centre, radius_hi, _bgr(color))
            else:
                _paste_tag(img, tags[m], centre, 2 * radius_hi, angles[f, m])
        low = cv2.resize(img, (camera.width_px, camera.height_px), interpolation=cv2.INTER_AREA)
        if noise_dn > 0:
            noisy = low + np.float32(noise_dn) * rng.standard_normal(low.shape, dtype=np.float32)
            low = np.clip(noisy, 0, 255).astype(np.uint8)
        writer.write(low)
    writer.release()
    return path


def _window(img: np.ndarray, centre_px: np.ndarray, reach_px: float) -> tuple[int, int, int, int]:
    """Bounds (x0, y0, x1, y1) of the part of ``img`` within ``reach_px`` of ``centre_px``."""
    h, w = img.shape[:2]
    x0, y0 = (max(0, int(np.floor(v - reach_px))) for v in centre_px)
    return x0, y0, min(w, int(np.ceil(centre_px[0] + reach_px)) + 1), min(h, int(np.ceil(centre_px[1] + reach_px)) + 1)


def _blend(img: np.ndarray, box: tuple[int, int, int, int], colour: np.ndarray, alpha: np.ndarray) -> None:
    x0, y0, x1, y1 = box
    roi = img[y0:y1, x0:x1].astype(np.float32)
    a = alpha[..., None]
    img[y0:y1, x0:x1] = np.round(roi * (1 - a) + colour * a).astype(np.uint8)


def _paint_disc(img: np.ndarray, centre_px: np.ndarray, radius_px: float, bgr: tuple[int, int, int]) -> None:
    """Disc of exact radius: each pixel covered by clip(r - d + 1/2, 0, 1) (d: its centre's distance)."""
    box = _window(img, centre_px, radius_px + 1)
    yy, xx = np.mgrid[box[1] : box[3], box[0] : box[2]]
    alpha = np.clip(radius_px - np.hypot(xx - centre_px[0], yy - centre_px[1]) + 0.5, 0.0, 1.0).astype(np.float32)
    _blend(img, box, np.asarray(bgr, np.float32), alpha)


def _paste_tag(img: np.ndarray, tag: np.ndarray, centre_px: np.ndarray, side_px: float, angle: float) -> None:
    """Draw a square tag image of side ``side_px`` centred on ``centre_px``, turned by ``angle``
    (counter-clockwise as seen in the world, y up), with a white quiet zone of half a module."""
    n = tag.shape[0]
    quiet = np.pad(tag, n // 12, constant_values=255)
    scale = side_px / n
    c, s = np.cos(-angle) * scale, np.sin(-angle) * scale
    half = (quiet.shape[0] - 1) / 2
    box = _window(img, centre_px, 0.75 * scale * quiet.shape[0] + 2)
    a = np.array([[c, -s, 0.0], [s, c, 0.0]])
    a[:, 2] = centre_px - np.array(box[:2]) - a[:, :2] @ np.array([half, half])
    size = (box[2] - box[0], box[3] - box[1])
    warped = cv2.warpAffine(quiet, a, size, flags=cv2.INTER_LINEAR, borderValue=0).astype(np.float32)
    alpha = cv2.warpAffine(np.full(quiet.shape, 255, np.uint8), a, size, flags=cv2.INTER_LINEAR, borderValue=0).astype(np.float32) / 255.0
    _blend(img, box, warped[..., None] / np.maximum(alpha[..., None], 1e-6), alpha)


def render_trajectory(
    path: str | Path,
    traj,
    scene,
    blocks: list[int],
    mm_per_px: float = 0.1,
    fps: float | None = None,
    marker_size_mm: float = 3.0,
    margin_mm: float = 3.0,
    **kwargs,
) -> tuple[Camera, np.ndarray]:
    """Render a simulated trajectory (one frame per output time) with a marker on the centroid of
    each of ``blocks``. Returns the camera and the true marker positions (n_frames, n_blocks, 2) mm."""
    from metarobo.geometry import mass_properties
    from metarobo.render import deformed_corners

    corners = scene.design.corners if scene.design.corners.dim() == 3 else scene.design.corners[0]
    polys = deformed_corners(corners, traj.q[0])
    centroids = mass_properties(corners.detach().double()).centroid.numpy()
    q = traj.q[0].detach().cpu().numpy()
    truth = centroids[blocks][None] + q[:, blocks, :2]
    t = traj.t.detach().cpu().numpy()
    fps = fps or 1.0 / float(np.mean(np.diff(t)))
    camera = Camera.framing(polys, mm_per_px, margin_mm)
    render_video(path, truth, camera, fps, marker_size_mm, polygons_mm=polys, angles_rad=q[:, blocks, 2], **kwargs)
    return camera, truth
