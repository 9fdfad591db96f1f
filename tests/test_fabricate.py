"""Fabrication export: bodies, volumes, layouts round trip, refusals, CLI (issue 8)."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from manifold3d import Manifold, Mesh64
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import unary_union

from metarobo import cli
from metarobo.errors import ConfigError
from metarobo.fabricate import (
    FabricationParams,
    build_bodies,
    build_layout,
    check_printable,
    export,
    load_design_input,
    manufacturability_report,
    read_layout,
    si_pins,
    write_3mf,
    write_dxf,
    write_svg,
)
from metarobo.geometry import Design, DesignError, rotating_squares


@pytest.fixture(scope="module")
def small() -> Design:
    return rotating_squares(4, 3)


def _manifold(mesh: trimesh.Trimesh) -> Manifold:
    return Manifold(Mesh64(vert_properties=np.ascontiguousarray(mesh.vertices, dtype=np.float64),
                           tri_verts=np.ascontiguousarray(mesh.faces, dtype=np.uint32)))


def _strip_footprint(corners: np.ndarray, hinge: list[int], half: float, reach: float) -> Polygon:
    """Bare hinge band plus an anchor of ``reach`` mm into each block along its corner's bisector,
    joined by discs at the corners: built piece by piece, independently of the exporter's path buffer."""
    a, i, b, j = hinge

    def inward(block: int, corner: int) -> np.ndarray:
        c = corners[block]
        d = sum((c[(corner + s) % 4] - c[corner]) / np.linalg.norm(c[(corner + s) % 4] - c[corner]) for s in (-1, 1))
        return d / np.linalg.norm(d)

    start, end = corners[a, i], corners[b, j]
    pieces = [LineString([start, end]).buffer(half, cap_style="flat"), Point(start).buffer(half, 64), Point(end).buffer(half, 64)]
    pieces += [LineString([x, x + reach * inward(blk, k)]).buffer(half, cap_style="flat") for x, blk, k in ((start, a, i), (end, b, j))]
    return unary_union(pieces)


def _expected_pla_volume(design: Design, p: FabricationParams) -> float:
    """Block areas x thickness minus slits (strip + clearance) and pin holes, from shapely alone."""
    corners = design.corners.numpy()
    blocks = [Polygon(c) for c in corners]
    volume = sum(b.area for b in blocks) * p.plate_thickness
    slit_height = min((p.hinge_thickness or p.plate_thickness) + p.clearance, p.plate_thickness)
    for h in design.hinges.tolist():
        slit = _strip_footprint(corners, h, p.hinge_width / 2 + p.clearance, p.anchor + p.clearance)
        volume -= (slit.intersection(blocks[h[0]]).area + slit.intersection(blocks[h[2]]).area) * slit_height
    volume -= sum(math.pi * (dia / 2) ** 2 for _, dia in p.pins) * p.plate_thickness
    return volume


@pytest.mark.parametrize(
    "params",
    [
        FabricationParams(pins=((5, 1.6), (6, 2.0))),
        FabricationParams(hinge_thickness=2.0, clearance=0.1, hinge_width=1.2),
    ],
    ids=["through-thickness", "thin-hinge-clearance"],
)
def test_bodies_watertight_volumes_and_disjoint(small: Design, params: FabricationParams) -> None:
    layout = build_layout(small, params)
    bodies = build_bodies(layout)
    assert bodies.pla.is_watertight and bodies.tpu.is_watertight
    expected = _expected_pla_volume(small, params)
    assert bodies.pla.volume == pytest.approx(expected, rel=5e-3)
    corners = small.corners.numpy()
    strips = sum(_strip_footprint(corners, h, params.hinge_width / 2, params.anchor).area for h in small.hinges.tolist())
    assert bodies.tpu.volume == pytest.approx(strips * params.strip_height, rel=1e-3)  # 64-gon discs vs the exporter's
    overlap = (_manifold(bodies.pla) ^ _manifold(bodies.tpu)).volume()
    assert overlap < 1e-6 * bodies.pla.volume


def test_report_numbers_and_warnings(small: Design) -> None:
    layout = build_layout(small, FabricationParams(pins=((5, 1.6),)))
    report = manufacturability_report(layout, build_bodies(layout))
    assert report["bed_fit"] and report["warnings"] == []
    # anchor end: 2 mm along the bisector of a 90 deg corner, strip half-width 0.5 mm
    assert report["min_wall_mm"] == pytest.approx(2 * math.sin(math.radians(45)) - 0.5 * math.cos(math.radians(45)))
    assert report["min_gap_mm"] > report["nozzle_mm"]

    long_anchor = build_layout(small, FabricationParams(anchor=20.0))  # past the block diagonal
    kinds = {w["kind"] for w in manufacturability_report(long_anchor, build_bodies(long_anchor))["warnings"]}
    assert "anchor_leaves_block" in kinds

    wide = build_layout(small, FabricationParams(hinge_width=1.8, nozzle=0.8))
    warnings = manufacturability_report(wide, build_bodies(wide))["warnings"]
    assert any(w["kind"] == "thin_wall" and w["blocks"] and "hinge" in w for w in warnings)


def test_layout_round_trip(tmp_path, small: Design) -> None:
    noisy = small.with_corners(small.corners + 0.3 * torch.rand(small.corners.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64))
    layout = build_layout(noisy, FabricationParams(pins=((5, 1.6),), clamp_tabs=(0,)))
    for name, write in (("d.svg", write_svg), ("d.dxf", write_dxf)):
        write(layout, tmp_path / name, labels=True)
        back = read_layout(tmp_path / name)
        assert (back.n_cols, back.n_rows) == (4, 3)
        assert (back.corners - noisy.corners).abs().max().item() < 1e-6


def test_3mf_holds_two_named_watertight_objects(tmp_path, small: Design) -> None:
    bodies = build_bodies(build_layout(small))
    write_3mf(bodies, tmp_path / "d.3mf")
    ns = {"m": "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"}
    root = ET.fromstring(zipfile.ZipFile(tmp_path / "d.3mf").read("3D/3dmodel.model"))
    objects = root.findall("m:resources/m:object", ns)
    assert [o.get("name") for o in objects] == ["PLA", "TPU"]
    assert len(root.findall("m:build/m:item", ns)) == 2
    for obj, body in zip(objects, (bodies.pla, bodies.tpu)):
        v = np.array([[float(e.get(k)) for k in "xyz"] for e in obj.iter(f"{{{ns['m']}}}vertex")])
        f = np.array([[int(e.get(k)) for k in ("v1", "v2", "v3")] for e in obj.iter(f"{{{ns['m']}}}triangle")])
        mesh = trimesh.Trimesh(v, f)
        assert mesh.is_watertight and mesh.volume == pytest.approx(body.volume)


def test_refusals(small: Design) -> None:
    big = rotating_squares(13, 7, spacing=30.0)
    with pytest.raises(DesignError, match=r"extent 3\d\d\.\d x 2\d\d\.\d mm does not fit the 200 x 200 mm print bed"):
        check_printable(build_layout(big))
    check_printable(build_layout(rotating_squares(13, 7)))  # default 15 mm spacing fits
    with pytest.raises(DesignError, match="unknown pin block id 99"):
        build_layout(small, FabricationParams(pins=((99, 1.6),)))
    with pytest.raises(DesignError, match="pin hole of 12 mm in block 5 does not fit"):
        build_layout(small, FabricationParams(pins=((5, 12.0),)))
    with pytest.raises(DesignError, match="clamp tab on block 5 .* not on the grid boundary"):
        build_layout(small, FabricationParams(clamp_tabs=(5,)))
    with pytest.raises(ConfigError, match="hinge_thickness"):
        FabricationParams(hinge_thickness=6.0)
    with pytest.raises(ConfigError, match="actuated"):
        si_pins([1, 2, 3])
    assert si_pins([7, 4]) == ((7, 1.6), (4, 2.0))


def test_run_folder_input(tmp_path, small: Design) -> None:
    run = tmp_path / "run"
    run.mkdir()
    np.save(run / "design_optimized.npy", small.corners.numpy())  # (n_blocks, 4, 2): grid from config
    (run / "config.yaml").write_text("design:\n  n_cols: 4\n  n_rows: 3\n")
    loaded = load_design_input(run)
    assert (loaded.n_cols, loaded.n_rows) == (4, 3) and torch.equal(loaded.corners, small.corners)
    with pytest.raises(DesignError, match="neither design.npy"):
        load_design_input(tmp_path)


def test_export_writes_requested_formats_only(tmp_path, small: Design) -> None:
    result = export(small, tmp_path / "out", formats=("svg",))
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["layout.png", "layout.svg", "report.json"]
    assert result.report["pla_volume_mm3"] > 0


def test_cli_end_to_end(tmp_path, monkeypatch, capsys, small: Design) -> None:
    assert "metarobo.commands.export" in cli.command_modules()
    run = tmp_path / "run"
    run.mkdir()
    small.save(run / "design.npy")
    out = tmp_path / "export"
    argv = ["export", str(run), "--out", str(out), "--actuated", "5,6", "--clamp-tab", "0", "--labels"]
    assert cli.main(argv) == 0
    names = {"layout.svg", "layout.dxf", "pla.stl", "tpu.stl", "design.3mf", "report.json", "layout.png"}
    assert {p.name for p in out.iterdir()} == names
    report = json.loads((out / "report.json").read_text())
    assert report["pin_holes"] == [{"block": 5, "diameter_mm": 1.6}, {"block": 6, "diameter_mm": 2.0}]
    assert report["watertight"] == {"pla": True, "tpu": True}
    assert "exported 4 x 3 design" in capsys.readouterr().out

    assert cli.main(argv) == 2
    assert "already exists and is not empty" in capsys.readouterr().err
    assert cli.main(argv[:2] + ["--out", str(out), "--format", "svg,dxf", "--format", "stl", "--force"]) == 0
    assert {p.name for p in out.iterdir()} == names - {"design.3mf"}
    assert cli.main(argv[:2] + ["--out", str(tmp_path / "x"), "--format", "obj"]) == 2
    assert "unknown export format(s) obj" in capsys.readouterr().err
    assert cli.main(["export", str(run), "--out", str(tmp_path / "y"), "--pin", "99:2"]) == 2
    assert "unknown pin block id 99" in capsys.readouterr().err


def test_run_folder_pins_go_to_the_blocks_its_config_drives(tmp_path) -> None:
    from metarobo.fabricate import actuated_blocks
    from metarobo.scene import load_config, scene_from_config

    config = Path(__file__).resolve().parents[1] / "experiments" / "demo_small.yaml"
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(config.read_text())
    scene = scene_from_config(load_config(config))
    scene.design.save(run / "design.npy")
    assert actuated_blocks(run) == [d.block for d in scene.drives]
    assert actuated_blocks(run / "design.npy") == []  # a bare design file names no actuator
