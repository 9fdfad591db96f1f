"""``metarobo track VIDEO --out DIR``: marker trajectories (mm) from a video."""

from __future__ import annotations

import argparse

from metarobo.errors import ConfigError
from metarobo.outputs import FORCE_HELP, prepare_out_dir, write_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``track`` verb."""
    p = sub.add_parser(
        "track",
        help="track markers in a video: tracks.csv/.npz (mm), overlay video, result.json",
        description="Track coloured disc markers (--method color --color RRGGBB) or ArUco tags (--method aruco) "
        "in a video. Scale from --mm-per-px or from the markers' known size (--marker-size-mm: disc diameter or "
        "tag side). Writes DIR/tracks.csv (frame,t_s,marker,x_mm,y_mm; empty x/y where a marker is lost), "
        "DIR/tracks.npz, DIR/overlay.mp4 and DIR/result.json (scale, lost frames per marker).",
    )
    p.add_argument("video", help="video file (anything OpenCV reads)")
    p.add_argument("--out", required=True, help="output folder (refused if it exists and is not empty, unless --force)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.add_argument("--method", choices=["color", "aruco"], default="color", help="marker type (default color)")
    p.add_argument("--color", default="ff0000", help="marker colour RRGGBB for --method color (default ff0000)")
    scale = p.add_mutually_exclusive_group()
    scale.add_argument("--mm-per-px", type=float, help="image scale (mm per pixel)")
    scale.add_argument("--marker-size-mm", type=float, help="known disc diameter / tag side (mm): sets the scale")
    p.add_argument("--n-markers", type=int, help="colour markers to follow (default: as many as in the first frame)")
    p.add_argument("--max-jump-px", type=float, help="largest distance of a detection from the marker's predicted position (px; default one diameter)")
    p.add_argument("--tolerance", type=float, default=0.35, help="colour distance that seeds a marker (fraction, default 0.35)")
    p.add_argument("--aruco-dictionary", default="DICT_4X4_50", help="ArUco dictionary (default DICT_4X4_50)")
    p.add_argument("--fps", type=float, help="frame rate (default: the video's)")
    p.add_argument("--no-overlay", action="store_true", help="skip the overlay video")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Track, write the outputs, print a one-line summary per marker."""
    from metarobo.tracking import read_frames, track_video, write_tracks

    read_frames(args.video)  # an unreadable video fails before the output folder is touched
    if args.mm_per_px is None and args.marker_size_mm is None:
        raise ConfigError("no scale: give --mm-per-px or --marker-size-mm (disc diameter or tag side in mm)")
    out = prepare_out_dir(args.out, force=args.force)
    tracks = track_video(
        args.video, method=args.method, color=args.color, mm_per_px=args.mm_per_px, marker_size_mm=args.marker_size_mm,
        n_markers=args.n_markers, max_jump_px=args.max_jump_px, tolerance=args.tolerance,
        aruco_dictionary=args.aruco_dictionary, fps=args.fps, overlay=None if args.no_overlay else out / "overlay.mp4",
    )
    write_tracks(tracks, out)
    write_json(out / "result.json", {"video": args.video, **tracks.summary()})
    lost = tracks.lost_frames()
    print(f"tracked {len(tracks.names)} markers over {tracks.t_s.size} frames at {tracks.mm_per_px:.5g} mm/px ({tracks.scale_source})")
    for name in tracks.names:
        print(f"  {name}: lost in {len(lost[name])} frames" + (f" (first {lost[name][:5]})" if lost[name] else ""))
    print(f"outputs in {out}")
    return 0
