"""Tracking on synthetic videos rendered from simulated motion (known ground truth)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import small_scene

from metarobo.cli import main
from metarobo.effects import GroundDamping, Hinges
from metarobo.options import SaveAt, Solver
from metarobo.simulate import simulate
from metarobo.synthetic_video import render_trajectory, render_video
from metarobo.tracking import read_tracks_csv, track_video

MM_PER_PX = 0.1


@pytest.fixture(scope="module")
def motion():
    """A 3 x 2 scene shaken at 30 Hz, 2 mm: 21 frames over 0.04 s (500 fps); markers on the four free blocks."""
    scene = small_scene(3, 2, effects=(Hinges(), GroundDamping()), f=30.0, amp=2.0)
    traj = simulate(scene, saveat=SaveAt(n_out=21), solver=Solver(cfl=1.0), t_end=0.04)
    return scene, traj, [1, 3, 4, 5]


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.nanmean((a**2).sum(-1))))


def test_color_markers_recovered_within_0p1_mm_rms(motion, tmp_path):
    scene, traj, blocks = motion
    video = tmp_path / "color.avi"
    camera, truth = render_trajectory(video, traj, scene, blocks, mm_per_px=MM_PER_PX, marker_size_mm=3.0, noise_dn=2.0)
    assert np.ptp(truth[:, :, 1], axis=0).max() > 1.5  # the markers really move (mm)
    sized = track_video(video, marker_size_mm=3.0, progress=False)
    assert sized.names == ["m0", "m1", "m2", "m3"] and not sized.lost.any()
    given = sized.xy_mm * (MM_PER_PX / sized.mm_per_px)  # the same pixels at the true scale
    err = given + np.array(camera.origin_mm) - truth  # markers numbered by rows from the bottom = block order
    print(f"colour tracking RMS {rms(err):.4f} mm at {MM_PER_PX} mm/px")
    assert rms(err) < 0.1
    # scale from the disc diameter: within 1 %, displacements within 0.1 mm RMS
    assert sized.mm_per_px == pytest.approx(MM_PER_PX, rel=0.01)
    disp = (sized.xy_mm - sized.xy_mm[:1]) - (truth - truth[:1])
    print(f"colour tracking, scale from a 3 mm disc: {sized.mm_per_px:.5f} mm/px, displacement RMS {rms(disp):.4f} mm")
    assert rms(disp) < 0.1


def test_aruco_tags_recovered_with_scale_from_tag_size(motion, tmp_path):
    scene, traj, blocks = motion
    video = tmp_path / "aruco.avi"
    camera, truth = render_trajectory(video, traj, scene, blocks, mm_per_px=MM_PER_PX, marker_size_mm=5.0, kind="aruco", noise_dn=2.0)
    tracks = track_video(video, method="aruco", marker_size_mm=5.0, progress=False)
    assert tracks.names == ["aruco0", "aruco1", "aruco2", "aruco3"] and not tracks.lost.any()
    assert tracks.mm_per_px == pytest.approx(MM_PER_PX, rel=0.01)
    disp = (tracks.xy_mm - tracks.xy_mm[:1]) - (truth - truth[:1])
    err = tracks.xy_mm * (MM_PER_PX / tracks.mm_per_px) + np.array(camera.origin_mm) - truth
    print(f"ArUco: scale {tracks.mm_per_px:.5f} mm/px, displacement RMS {rms(disp):.4f} mm; with the scale given, RMS {rms(err):.4f} mm")
    assert rms(disp) < 0.1 and rms(err) < 0.1


def test_cli_reports_lost_frames_instead_of_inventing_positions(tmp_path, capsys):
    from metarobo.tracking import Camera

    n = 30
    t = np.arange(n) / 100.0
    m0 = np.stack([6.0 + 2 * np.sin(2 * np.pi * 4 * t), np.full(n, 6.0)], -1)
    m1 = np.stack([np.full(n, 14.0), 8.0 + 2 * np.cos(2 * np.pi * 4 * t)], -1)
    pts = np.stack([m0, m1], 1)  # (frames, markers, 2) mm
    visible = np.ones((n, 2), bool)
    visible[10:15, 1] = False  # marker m1 hidden in frames 10..14
    camera = Camera(MM_PER_PX, 200, 160)
    video = render_video(tmp_path / "occluded.avi", pts, camera, 100.0, 2.5, color=(0, 200, 255), visible=visible, noise_dn=1.0)
    out = tmp_path / "out"
    assert main(["track", str(video), "--out", str(out), "--color", "00c8ff", "--mm-per-px", str(MM_PER_PX)]) == 0
    assert "m1: lost in 5 frames" in capsys.readouterr().out
    t_s, names, xy = read_tracks_csv(out / "tracks.csv")
    assert names == ["m0", "m1"] and t_s[1] == pytest.approx(0.01)
    lost = ~np.isfinite(xy[..., 0])
    assert lost[:, 1].nonzero()[0].tolist() == list(range(10, 15)) and not lost[:, 0].any()
    assert rms(xy - pts) < 0.1  # frames where both are seen
    csv_rows = (out / "tracks.csv").read_text().splitlines()
    assert csv_rows[0] == "frame,t_s,marker,x_mm,y_mm" and "10,0.100000,m1,," in csv_rows
    result = json.loads((out / "result.json").read_text())
    assert result["markers"]["m1"]["lost_frames"] == [10, 11, 12, 13, 14]
    assert (out / "overlay.mp4").stat().st_size > 1000 and (out / "tracks.npz").exists()
    assert main(["track", str(video), "--out", str(out), "--mm-per-px", "0.1"]) == 2  # no overwrite
    assert "already exists" in capsys.readouterr().err


def test_user_errors_name_the_problem(tmp_path, capsys):
    from metarobo.tracking import Camera

    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"not a video at all" * 10)
    assert main(["track", str(bad), "--out", str(tmp_path / "o1"), "--mm-per-px", "0.1"]) == 2
    assert "cannot read video" in capsys.readouterr().err
    assert main(["track", str(tmp_path / "missing.avi"), "--out", str(tmp_path / "o2"), "--mm-per-px", "0.1"]) == 2
    assert "does not exist" in capsys.readouterr().err
    video = render_video(tmp_path / "red.avi", np.full((3, 1, 2), 8.0), Camera(0.1, 160, 160), 30.0, 2.0)
    assert main(["track", str(video), "--out", str(tmp_path / "o3")]) == 2
    assert "no scale" in capsys.readouterr().err
    assert main(["track", str(video), "--out", str(tmp_path / "o4"), "--mm-per-px", "0.1", "--color", "00ff00"]) == 2
    assert "no marker of the given colour" in capsys.readouterr().err
    assert main(["track", str(video), "--out", str(tmp_path / "o5"), "--mm-per-px", "0.1", "--color", "red"]) == 2
    assert "six hex digits" in capsys.readouterr().err
    assert main(["track", str(video), "--out", str(tmp_path / "o6"), "--method", "aruco", "--mm-per-px", "0.1"]) == 2
    assert "no ArUco tag" in capsys.readouterr().err
