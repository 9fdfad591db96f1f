"""Marker tracking: video -> marker trajectories in mm (OpenCV).

Two methods, chosen by the user:

* ``color``: flat coloured discs (e.g. red stickers on the blocks). Pixels close to the colour
  seed a blob; each pixel's coverage ``alpha`` in [0, 1] comes from projecting its colour onto the
  line from the local background (median of a ring around the blob) to the marker colour, so
  anti-aliased edges count by the fraction they cover. The marker position is the
  coverage-weighted centroid (sub-pixel) and the disc diameter is 2 sqrt(sum(alpha) / pi) px.
* ``aruco``: ArUco tags (OpenCV's detector with sub-pixel corner refinement); the position is
  the mean of the four corners, the size the mean edge length, the name ``aruco<ID>``.

Scale: ``mm_per_px`` given, or from the markers' known size (disc diameter or tag side, mm)
measured in the video (median over all detections). Coordinates: x to the right, y up, origin at
the centre of the bottom-left pixel; pixel centres sit at integer pixel coordinates.

Colour markers are identified in the first frame where all of them are seen (numbered ``m0``,
``m1``, ... by rows from the bottom, left to right within a row) and followed, forward and then
backward from there, by a gated assignment to the positions a constant-velocity motion predicts
(the last position plus the displacement between the last two sightings per frame; a marker seen
once is predicted where it was). A marker without a detection inside the gate around its
prediction, or whose blob covers less than ``min_coverage`` of its usual area (partly hidden), is
reported lost for that frame (empty x/y in ``tracks.csv``): no position is ever invented. A
single marker takes the frame's only blob of its size wherever it is: there is nothing to confuse
it with.
"""

from __future__ import annotations

import csv
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment
from tqdm import tqdm

from metarobo.errors import ConfigError

__all__ = ["ARUCO_DICTIONARIES", "Camera", "Tracks", "parse_color", "read_frames", "read_tracks_csv", "track_video", "write_tracks"]

#: names accepted for ``aruco_dictionary``
ARUCO_DICTIONARIES = {name: getattr(cv2.aruco, name) for name in ("DICT_4X4_50", "DICT_5X5_50", "DICT_6X6_50", "DICT_APRILTAG_36h11")}


@dataclass(frozen=True)
class Camera:
    """Orthographic top view: ``mm_per_px`` (mm), image size (px), and ``origin_mm``, the world
    position (mm) of the bottom-left pixel's centre. x_px grows right, y_px down; y_mm grows up."""

    mm_per_px: float
    width_px: int
    height_px: int
    origin_mm: tuple[float, float] = (0.0, 0.0)

    def to_px(self, xy_mm: np.ndarray) -> np.ndarray:
        """World mm (..., 2) -> pixel coordinates (..., 2)."""
        xy = np.asarray(xy_mm, float)
        x = (xy[..., 0] - self.origin_mm[0]) / self.mm_per_px
        y = (self.height_px - 1) - (xy[..., 1] - self.origin_mm[1]) / self.mm_per_px
        return np.stack([x, y], -1)

    def to_mm(self, xy_px: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) -> world mm (..., 2)."""
        xy = np.asarray(xy_px, float)
        x = self.origin_mm[0] + xy[..., 0] * self.mm_per_px
        y = self.origin_mm[1] + ((self.height_px - 1) - xy[..., 1]) * self.mm_per_px
        return np.stack([x, y], -1)

    @classmethod
    def framing(cls, points_mm: np.ndarray, mm_per_px: float, margin_mm: float = 5.0) -> Camera:
        """A camera whose image covers every point (..., 2) mm with ``margin_mm`` around them."""
        pts = np.asarray(points_mm, float).reshape(-1, 2)
        lo, hi = pts.min(0) - margin_mm, pts.max(0) + margin_mm
        size = np.ceil((hi - lo) / mm_per_px).astype(int) + 1
        size += size % 2  # even sizes suit every codec
        return cls(float(mm_per_px), int(size[0]), int(size[1]), (float(lo[0]), float(lo[1])))


@dataclass
class Tracks:
    """Tracked markers: ``xy_mm`` (n_frames, n_markers, 2), NaN where a marker is lost; ``t_s``
    (n_frames,) s; ``names`` per marker; ``size_px`` (n_frames, n_markers) marker diameter or tag
    side (px); the scale used and where it came from."""

    t_s: np.ndarray
    names: list[str]
    xy_mm: np.ndarray
    size_px: np.ndarray
    mm_per_px: float
    scale_source: str
    method: str
    frame_size_px: tuple[int, int]
    fps: float
    info: dict = field(default_factory=dict)

    @property
    def lost(self) -> np.ndarray:
        """(n_frames, n_markers) True where the marker was not found."""
        return ~np.isfinite(self.xy_mm[..., 0])

    def lost_frames(self) -> dict[str, list[int]]:
        """Marker name -> frames where it was lost."""
        return {n: np.flatnonzero(self.lost[:, k]).tolist() for k, n in enumerate(self.names)}

    def summary(self) -> dict:
        """Plain-data summary for result.json."""
        lost = self.lost_frames()
        return {
            "method": self.method,
            "n_frames": int(self.t_s.size),
            "fps": self.fps,
            "frame_size_px": list(self.frame_size_px),
            "mm_per_px": self.mm_per_px,
            "scale_source": self.scale_source,
            "markers": {
                n: {"n_lost_frames": len(lost[n]), "lost_frames": lost[n],
                    "median_size_px": float(np.nanmedian(self.size_px[:, k])) if np.isfinite(self.size_px[:, k]).any() else None}
                for k, n in enumerate(self.names)
            },
            **self.info,
        }


def parse_color(text: str) -> tuple[int, int, int]:
    """``RRGGBB`` (optionally with a leading #) -> (r, g, b) in 0..255."""
    s = text.strip().lstrip("#")
    if len(s) != 6:
        raise ConfigError(f"colour {text!r} must be six hex digits RRGGBB, e.g. ff0000 for red")
    try:
        return int(s[0:2], 16), int(s[2:4], 16), int(s[4:6], 16)
    except ValueError:
        raise ConfigError(f"colour {text!r} must be six hex digits RRGGBB, e.g. ff0000 for red") from None


def read_frames(path: str | Path) -> tuple[Iterator[np.ndarray], int, float]:
    """Open a video: (iterator over RGB uint8 frames, frame count (may be 0 if unknown), fps).
    Raises ConfigError when the file is missing or cannot be decoded."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"video {path} does not exist")
    cap = cv2.VideoCapture(str(path))
    ok, first = cap.read() if cap.isOpened() else (False, None)
    if not ok:
        cap.release()
        raise ConfigError(f"cannot read video {path}: OpenCV could not decode a frame (unsupported or corrupt file)")
    n, fps = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), float(cap.get(cv2.CAP_PROP_FPS))

    def frames() -> Iterator[np.ndarray]:
        frame = first
        try:
            while frame is not None:
                yield cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                ok, frame = cap.read()
                frame = frame if ok else None
        finally:
            cap.release()

    return frames(), n, fps


# ---------------------------------------------------------------------------- detectors
def detect_color(frame: np.ndarray, color: tuple[int, int, int], tolerance: float = 0.35, min_area_px: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """Colour discs in an RGB frame: (centres (k, 2) px, coverage areas (k,) px^2).

    ``tolerance``: RGB distance to the colour that seeds a blob, as a fraction of the distance
    from the colour to black/white (the farther of the two)."""
    img = frame.astype(np.float32)
    c = np.asarray(color, np.float32)
    span = max(np.linalg.norm(c), np.linalg.norm(255.0 - c))
    seed = (np.linalg.norm(img - c, axis=-1) < tolerance * span).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(seed, connectivity=8)
    centres, areas = [], []
    h, w = seed.shape
    for k in range(1, n):
        x0, y0, bw, bh, area = stats[k]
        if area < min_area_px:
            continue
        pad = 4
        xa, ya, xb, yb = max(0, x0 - pad), max(0, y0 - pad), min(w, x0 + bw + pad), min(h, y0 + bh + pad)
        blob = (labels[ya:yb, xa:xb] == k).astype(np.uint8)
        inner = cv2.dilate(blob, np.ones((5, 5), np.uint8))
        ring = cv2.dilate(blob, np.ones((9, 9), np.uint8)) & ~inner.astype(bool)
        patch = img[ya:yb, xa:xb]
        bg = np.median(patch[ring.astype(bool)], axis=0) if ring.any() else np.zeros(3, np.float32)
        d = c - bg
        alpha = np.clip(((patch - bg) @ d) / max(float(d @ d), 1e-6), 0.0, 1.0) * inner
        total = float(alpha.sum())
        if total <= 0:
            continue
        yy, xx = np.mgrid[ya:yb, xa:xb]
        centres.append(((alpha * xx).sum() / total, (alpha * yy).sum() / total))
        areas.append(total)
    return np.asarray(centres, float).reshape(-1, 2), np.asarray(areas, float)


def _aruco_detector(dictionary: str) -> cv2.aruco.ArucoDetector:
    if dictionary not in ARUCO_DICTIONARIES:
        raise ConfigError(f"unknown ArUco dictionary {dictionary!r}; use one of {sorted(ARUCO_DICTIONARIES)}")
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARIES[dictionary]), params)


def detect_aruco(frame: np.ndarray, detector: cv2.aruco.ArucoDetector) -> dict[int, tuple[np.ndarray, float]]:
    """ArUco tags in an RGB frame: tag id -> (centre (2,) px, mean side length px)."""
    corners, ids, _ = detector.detectMarkers(cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY))
    out = {}
    for quad, tag in zip(corners, [] if ids is None else ids.ravel()):
        q = quad.reshape(4, 2).astype(float)
        out[int(tag)] = (q.mean(0), float(np.linalg.norm(q - np.roll(q, 1, 0), axis=1).mean()))
    return out


def order_rows(points: np.ndarray, row_tol: float) -> np.ndarray:
    """Indices of pixel points (k, 2) by rows from the image bottom (larger y_px first), left to
    right within a row; points whose y differ by less than ``row_tol`` px share a row."""
    order = np.argsort(-points[:, 1], kind="stable")
    rows, current = [], [order[0]]
    for i in order[1:]:
        if abs(points[i, 1] - points[current[0], 1]) < row_tol:
            current.append(i)
        else:
            rows.append(current)
            current = [i]
    rows.append(current)
    return np.concatenate([sorted(r, key=lambda i: points[i, 0]) for r in rows])


# ---------------------------------------------------------------------------- tracking
def _scale(mm_per_px: float | None, marker_size_mm: float | None, sizes_px: np.ndarray, what: str) -> tuple[float, str]:
    if mm_per_px is not None:
        if not mm_per_px > 0:
            raise ConfigError(f"mm_per_px must be positive, got {mm_per_px}")
        return float(mm_per_px), "given mm_per_px"
    if marker_size_mm is None:
        raise ConfigError(f"no scale: give --mm-per-px or --marker-size-mm (the {what} in mm)")
    if not marker_size_mm > 0:
        raise ConfigError(f"marker_size_mm must be positive, got {marker_size_mm}")
    size = float(np.nanmedian(sizes_px))
    return float(marker_size_mm) / size, f"{what} {marker_size_mm:g} mm = {size:.3f} px (median)"


def track_video(
    path: str | Path,
    method: str = "color",
    color: str | tuple[int, int, int] = "ff0000",
    mm_per_px: float | None = None,
    marker_size_mm: float | None = None,
    n_markers: int | None = None,
    max_jump_px: float | None = None,
    min_coverage: float = 0.7,
    tolerance: float = 0.35,
    aruco_dictionary: str = "DICT_4X4_50",
    fps: float | None = None,
    overlay: str | Path | None = None,
    progress: bool = True,
) -> Tracks:
    """Track the markers of the video at ``path``; see the module docstring.

    Args:
        method: ``color`` or ``aruco``.
        color: marker colour (``RRGGBB`` or an RGB triple) for ``color``.
        mm_per_px, marker_size_mm: scale (mm per pixel), or the known disc diameter / tag side (mm).
        n_markers: colour markers expected (default: the number found in the first frame).
        max_jump_px: largest distance (px) of a detection from the marker's predicted position
            (default: one marker diameter), widened by one step per frame a marker stays lost.
        min_coverage: a colour blob covering less than this fraction of the marker's median area
            is treated as hidden (lost).
        fps: frame rate (default: the video's); ``t_s = frame / fps``.
        overlay: write a video with the tracked positions drawn on the frames (mp4).
    """
    if method not in ("color", "aruco"):
        raise ConfigError(f"unknown tracking method {method!r}; use color or aruco")
    frames, n_frames, video_fps = read_frames(path)
    fps = fps or video_fps
    if not fps or not fps > 0:
        raise ConfigError(f"video {path} has no frame rate; pass --fps")
    rgb = parse_color(color) if isinstance(color, str) else tuple(int(v) for v in color)
    detector = _aruco_detector(aruco_dictionary) if method == "aruco" else None
    detections = []  # per frame: (points (k, 2), sizes (k,), ids or None)
    shape = None
    for frame in tqdm(frames, total=n_frames or None, desc="detecting markers", disable=not progress, unit="frame"):
        shape = frame.shape
        if detector is None:
            pts, areas = detect_color(frame, rgb, tolerance)
            detections.append((pts, areas, None))
        else:
            tags = detect_aruco(frame, detector)
            ids = sorted(tags)
            detections.append((np.array([tags[i][0] for i in ids]).reshape(-1, 2), np.array([tags[i][1] for i in ids]), ids))
    if detector is None:
        xy_px, size_px, names, info = _follow_color(detections, n_markers, max_jump_px, min_coverage, path)
        diam = 2.0 * np.sqrt(size_px / np.pi)
        scale, source = _scale(mm_per_px, marker_size_mm, diam, "disc diameter")
        size_px = diam
    else:
        all_ids = sorted({i for _, _, ids in detections for i in ids})
        if not all_ids:
            raise ConfigError(f"no ArUco tag ({aruco_dictionary}) found in any frame of {path}")
        xy_px = np.full((len(detections), len(all_ids), 2), np.nan)
        size_px = np.full((len(detections), len(all_ids)), np.nan)
        for f, (pts, sides, ids) in enumerate(detections):
            for p, s, i in zip(pts, sides, ids):
                xy_px[f, all_ids.index(i)] = p
                size_px[f, all_ids.index(i)] = s
        names, info = [f"aruco{i}" for i in all_ids], {"aruco_dictionary": aruco_dictionary}
        scale, source = _scale(mm_per_px, marker_size_mm, size_px, "tag side")
    h, w = shape[:2]
    cam = Camera(scale, w, h)
    tracks = Tracks(
        t_s=np.arange(len(detections)) / fps, names=names, xy_mm=cam.to_mm(xy_px), size_px=size_px, mm_per_px=scale,
        scale_source=source, method=method, frame_size_px=(w, h), fps=float(fps), info=info,
    )
    if overlay is not None:
        write_overlay(path, overlay, xy_px, names, fps)
    return tracks


def _follow_color(detections, n_markers, max_jump_px, min_coverage, path):
    """Identify colour markers in the first complete frame and follow them (see track_video)."""
    counts = np.array([len(p) for p, _, _ in detections])
    if counts.max(initial=0) == 0:
        raise ConfigError(f"no marker of the given colour found in any frame of {path} (check --color and --tolerance)")
    n = int(n_markers) if n_markers else int(counts[0]) if counts[0] else int(counts.max())
    full = np.flatnonzero(counts == n)
    if full.size == 0:
        raise ConfigError(f"no frame of {path} shows all {n} markers (most seen at once: {counts.max()})")
    f0 = int(full[0])
    pts0, areas0, _ = detections[f0]
    diam0 = float(np.median(2 * np.sqrt(areas0 / np.pi)))
    gate = max_jump_px or diam0
    order = order_rows(pts0, row_tol=diam0)
    n_f = len(detections)
    xy = np.full((n_f, n, 2), np.nan)
    area = np.full((n_f, n), np.nan)
    xy[f0], area[f0] = pts0[order], areas0[order]
    ref_area = areas0[order].copy()
    for direction in (1, -1):  # forward from the first complete frame, then backward to the start
        last = xy[f0].copy()  # last position seen (px)
        vel = np.zeros((n, 2))  # px per frame between the last two sightings (0 until a marker is seen twice)
        since = np.zeros(n)  # frames since the last sighting
        frames = range(f0 + 1, n_f) if direction == 1 else range(f0 - 1, -1, -1)
        for f in frames:
            since += 1
            pts, areas, _ = detections[f]
            whole = np.flatnonzero(areas >= min_coverage * ref_area[0])
            if n == 1 and whole.size == 1:  # the one marker and the one blob that can be it: no gate
                xy[f, 0], area[f, 0] = pts[whole[0]], areas[whole[0]]
            elif len(pts):
                predicted = last + vel * since[:, None]  # constant velocity
                dist = np.linalg.norm(predicted[:, None] - pts[None], axis=-1)
                rows, cols = linear_sum_assignment(dist)
                for r, c in zip(rows, cols):
                    if dist[r, c] <= gate * since[r] and areas[c] >= min_coverage * ref_area[r]:
                        xy[f, r], area[f, r] = pts[c], areas[c]
            seen = np.isfinite(xy[f, :, 0])
            vel[seen] = (xy[f, seen] - last[seen]) / since[seen, None]
            last[seen] = xy[f, seen]
            since[seen] = 0
    extra = int(np.maximum(counts - n, 0).sum())
    info = {"first_complete_frame": f0, "extra_detections_ignored": extra, "gate_px": gate}
    return xy, area, [f"m{k}" for k in range(n)], info


def write_overlay(video: str | Path, out: str | Path, xy_px: np.ndarray, names: list[str], fps: float) -> None:
    """Video (mp4) of ``video``'s frames with each tracked marker circled and named, a trail of
    its last positions, and 'lost' listed where a marker was not found."""
    frames, n, _ = read_frames(video)
    writer = None
    palette = [(0, 255, 0), (255, 255, 0), (0, 255, 255), (255, 0, 255), (255, 128, 0), (128, 128, 255)]
    for f, frame in enumerate(tqdm(frames, total=n or None, desc="writing overlay", unit="frame", leave=False)):
        img = cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
        if writer is None:
            writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, (img.shape[1], img.shape[0]))
            if not writer.isOpened():
                raise ConfigError(f"cannot write overlay video {out}")
        lost = []
        for k, name in enumerate(names):
            colour = palette[k % len(palette)]
            trail = xy_px[max(0, f - 30) : f + 1, k]
            trail = trail[np.isfinite(trail[:, 0])]
            if len(trail) > 1:
                cv2.polylines(img, [np.round(trail * 16).astype(np.int32)], False, colour, 1, cv2.LINE_AA, shift=4)
            if np.isfinite(xy_px[f, k, 0]):
                centre = tuple(int(v) for v in np.round(xy_px[f, k] * 16))
                cv2.circle(img, centre, 6 * 16, colour, 1, cv2.LINE_AA, shift=4)
                cv2.putText(img, name, (centre[0] // 16 + 8, centre[1] // 16 - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
            else:
                lost.append(name)
        label = f"frame {f}" + (f"  lost: {', '.join(lost)}" if lost else "")
        cv2.putText(img, label, (5, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        writer.write(img)
    writer.release()


def write_tracks(tracks: Tracks, out_dir: str | Path) -> None:
    """``tracks.csv`` (frame,t_s,marker,x_mm,y_mm; empty x/y where lost) and ``tracks.npz``
    (t_s, names, x_mm, y_mm (n_frames, n_markers) with NaN where lost, size_px, mm_per_px)."""
    out = Path(out_dir)
    with open(out / "tracks.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "t_s", "marker", "x_mm", "y_mm"])
        for f, t in enumerate(tracks.t_s):
            for k, name in enumerate(tracks.names):
                x, y = tracks.xy_mm[f, k]
                w.writerow([f, f"{t:.6f}", name, "" if np.isnan(x) else f"{x:.5f}", "" if np.isnan(y) else f"{y:.5f}"])
    np.savez(
        out / "tracks.npz", t_s=tracks.t_s, names=np.array(tracks.names), x_mm=tracks.xy_mm[..., 0], y_mm=tracks.xy_mm[..., 1],
        size_px=tracks.size_px, mm_per_px=tracks.mm_per_px,
    )


def read_tracks_csv(path: str | Path) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Read a ``tracks.csv``: (t_s (n_frames,), marker names, xy_mm (n_frames, n_markers, 2), NaN where lost)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"tracks file {path} does not exist")
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or not {"frame", "t_s", "marker", "x_mm", "y_mm"} <= set(rows[0]):
        raise ConfigError(f"{path}: expected columns frame,t_s,marker,x_mm,y_mm")
    frames = sorted({int(r["frame"]) for r in rows})
    names = list(dict.fromkeys(r["marker"] for r in rows))
    xy = np.full((len(frames), len(names), 2), np.nan)
    t = np.zeros(len(frames))
    index = {f: i for i, f in enumerate(frames)}
    for r in rows:
        i, k = index[int(r["frame"])], names.index(r["marker"])
        t[i] = float(r["t_s"])
        if r["x_mm"] != "" and r["y_mm"] != "":
            xy[i, k] = float(r["x_mm"]), float(r["y_mm"])
    return t, names, xy
