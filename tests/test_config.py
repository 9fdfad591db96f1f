"""metarobo.config: every shipped config parses with the config module; an unknown key in any
section is refused naming the file and its line; the defaults live in one place and agree with the
functions whose keywords they feed (simulate, rotating_squares, the stage limits)."""

from __future__ import annotations

import dataclasses
import inspect
import re
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import yaml
from test_config_keys import KIND  # the kind of each shipped config that is not an optimisation config (what its command reads it as)

from metarobo import config
from metarobo.config import (
    DESIGN_DEFAULTS,
    DTYPES,
    GRID_DEFAULTS,
    KINDS,
    SIMULATION_DEFAULTS,
    VELOCITY_DEFAULTS,
    ConfigFile,
    load,
    read_config,
    simulation_section,
)
from metarobo.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"
SHIPPED = sorted([*EXPERIMENTS.glob("*.yaml"), *(EXPERIMENTS / "rules").glob("*.yaml")])


def _kind(path: Path) -> str:
    return KIND.get(path.stem, "optimisation")


def _mapping_sections(data: dict, schema: dict, at: str = "") -> list[str]:
    """Dotted paths of every strictly checked mapping in ``data`` (the top level too), lists and
    typed entries included."""
    out = [at]
    for key, value in data.items():
        if isinstance(key, str) and key.startswith("_"):
            continue
        sub, dotted = schema.get(key), f"{at}.{key}" if at else str(key)
        if isinstance(sub, dict) and isinstance(value, dict):
            out += _mapping_sections(value, sub, dotted)
        elif isinstance(sub, list) and isinstance(value, list):
            out += [f"{dotted}[{i}]" for i, v in enumerate(value) if isinstance(v, dict) and isinstance(sub[0], (dict, config.Typed, config.Either))]
        elif isinstance(sub, config.Typed) and isinstance(value, dict):
            out.append(dotted)
    return out


def _get(data: dict, dotted: str):
    for part in re.findall(r"[^.\[\]]+|\[\d+\]", dotted):
        data = data[int(part[1:-1])] if part.startswith("[") else data[part]
    return data


@pytest.mark.parametrize("path", SHIPPED, ids=[str(p.relative_to(EXPERIMENTS)) for p in SHIPPED])
def test_every_shipped_config_parses(path):
    assert len(SHIPPED) >= 25
    cf = load(path, _kind(path))
    assert isinstance(cf, ConfigFile) and cf.kind == _kind(path) and cf.data["_base_dir"] == str(path.parent)
    assert cf.lines and min(cf.lines.values()) >= 1
    if "simulation" in cf.data:  # the section parses into its typed model with every use's defaults
        for use in SIMULATION_DEFAULTS:
            sim = cf.simulation(use)
            assert sim.n_periods == cf.data["simulation"].get("n_periods", SIMULATION_DEFAULTS[use].n_periods)
            assert sim.torch_dtype in DTYPES.values()


@pytest.mark.parametrize("path", SHIPPED, ids=[str(p.relative_to(EXPERIMENTS)) for p in SHIPPED])
def test_an_unknown_key_in_every_section_names_file_and_line(tmp_path, path):
    kind = _kind(path)
    data, _ = read_config(path)
    data.pop("_base_dir")
    sections = _mapping_sections(data, KINDS[kind])
    assert len(sections) >= 2
    for at in sections:
        cfg = yaml.safe_load(yaml.safe_dump(data))
        (_get(cfg, at) if at else cfg)["zz_not_a_key"] = 1
        bad = tmp_path / path.name
        text = yaml.safe_dump(cfg, sort_keys=False)
        bad.write_text(text)
        line = next(i for i, t in enumerate(text.splitlines(), 1) if "zz_not_a_key" in t)
        key = f"{at}.zz_not_a_key" if at else "zz_not_a_key"
        with pytest.raises(ConfigError) as err:
            load(bad, kind)
        assert str(err.value).startswith(f"{bad}:{line}: {key}: unknown key"), (at, str(err.value))
        assert "\n" not in str(err.value)


def test_the_issue_example_names_file_line_and_the_right_key(tmp_path, monkeypatch):
    text = (EXPERIMENTS / "figure8.yaml").read_text()
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith("simulation: {n_periods: 20"))
    (tmp_path / "experiments").mkdir()
    (tmp_path / "experiments" / "figure8.yaml").write_text(text.replace("{n_periods: 20", "{n_perods: 20"))
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as err:
        load("experiments/figure8.yaml", "optimisation")
    assert str(err.value) == f"experiments/figure8.yaml:{line}: simulation.n_perods: unknown key (did you mean 'n_periods'?)"


def test_values_name_their_line_and_toml_names_the_file(tmp_path):
    path = tmp_path / "scene.yaml"
    path.write_text("grid:\n  n_cols: 4\n  n_rows: 2.5\ndrives:\n  - block: 0\n    signal: {type: sine, frequency_hz: -3}\n")
    with pytest.raises(ConfigError, match=re.escape(f"{path}:3: grid.n_rows: must be an integer")):
        load(path, "scene")
    path.write_text("drives:\n  - block: 0\n    signal: {type: sine, frequency_hz: -3}\n")
    with pytest.raises(ConfigError, match=re.escape(f"{path}:3: drives[0].signal.frequency_hz: must be a positive finite number, got -3")):
        load(path, "scene")
    toml = tmp_path / "scene.toml"
    toml.write_text("[grid]\nn_colz = 4\n")
    with pytest.raises(ConfigError, match=re.escape(f"{toml}: grid.n_colz: unknown key (did you mean 'n_cols'?)")):
        load(toml, "scene")


def test_simulation_defaults_per_use():
    base = dataclasses.asdict(SIMULATION_DEFAULTS["simulate"])
    assert {use: d.n_periods for use, d in SIMULATION_DEFAULTS.items()} == {"simulate": 5, "optimise": 10, "walker_floor": 20}
    differ = {"simulate": {}, "optimise": {"n_periods": 10}, "walker_floor": {"n_periods": 20, "cfl": 1.0, "dtype": "float32"}}
    for use, d in SIMULATION_DEFAULTS.items():
        assert {k: v for k, v in dataclasses.asdict(d).items() if v != base[k]} == differ[use]
    assert simulation_section({}, "optimise").n_periods == 10 and simulation_section({"simulation": {"n_periods": 3}}, "optimise").n_periods == 3
    with pytest.raises(ConfigError, match=re.escape("simulation.n_perods: unknown key (did you mean 'n_periods'?)")):
        simulation_section({"simulation": {"n_perods": 3}})


def test_the_simulate_defaults_are_simulates_keywords():
    from metarobo.simulate import DEFAULT_CFL, DEFAULT_SOLVER, simulate

    kw = {k: p.default for k, p in inspect.signature(simulate).parameters.items() if p.default is not inspect.Parameter.empty}
    d = SIMULATION_DEFAULTS["simulate"]
    assert (d.solver, d.cfl) == (DEFAULT_SOLVER, DEFAULT_CFL)
    args = d.simulate_args(SimpleNamespace(drive_period=0.1))  # a scene's drive period sets t_end
    for key in ("saveat", "solver", "gradient", "checks", "device", "compile", "backend"):
        assert args[key] == kw[key], key
    assert args["dtype"] == kw["dtype"] == DTYPES[d.dtype] == torch.float64


def test_the_readers_take_their_defaults_from_the_config_module():
    from metarobo.geometry import rotating_squares
    from metarobo.hardware.limits import XLA_5_55_1250
    from metarobo.hardware.protocol import ACCE_FULL_SCALE_MM_S2
    from metarobo.optimize import ConstraintSettings, sim_settings
    from metarobo.walker import drive_settings, overlap_tolerance

    opt = SIMULATION_DEFAULTS["optimise"]
    assert dataclasses.asdict(sim_settings({})) == dataclasses.asdict(opt)
    c = ConstraintSettings()
    assert (c.max_speed_mm_s, c.max_accel_mm_s2) == (XLA_5_55_1250.max_speed_mm_s, 1e3 * XLA_5_55_1250.max_accel_m_s2) == (400.0, 840e3)
    assert ACCE_FULL_SCALE_MM_S2 == c.max_accel_mm_s2
    walker = {"struts": [{"signal": {"frequency_hz": 5.0, "amplitude_mm": 1.0}}]}
    assert drive_settings(walker) == (5.0, 1.0, 20, VELOCITY_DEFAULTS.n_cycles, VELOCITY_DEFAULTS.forward) == (5.0, 1.0, 20, 4, 1.0)
    assert overlap_tolerance(walker) == SIMULATION_DEFAULTS["walker_floor"].max_overlap_mm
    from envs.full_model import FullWalkerBatch
    from metarobo.walker import floor_study

    floor = SIMULATION_DEFAULTS["walker_floor"]
    assert inspect.signature(floor_study).parameters["sim"].default is floor and (floor.cfl, floor.dtype) == (1.0, "float32")
    kw = inspect.signature(FullWalkerBatch).parameters
    assert (kw["cfl"].default, kw["dtype"].default) == (floor.cfl, torch.float32)
    kw = inspect.signature(rotating_squares).parameters
    assert (kw["angle_deg"].default, kw["spacing"].default, kw["hinge_ratio"].default) == (
        DESIGN_DEFAULTS.angle_deg, DESIGN_DEFAULTS.spacing_mm, DESIGN_DEFAULTS.hinge_ratio)
    from metarobo.scene import scene_from_config

    d = scene_from_config({"effects": ["hinges"]}).design
    assert (d.n_cols, d.n_rows) == (GRID_DEFAULTS["n_cols"], GRID_DEFAULTS["n_rows"])
    assert config.design_type(None) == config.DEFAULT_DESIGN_TYPE == KINDS["scene"]["design"].default == "rotating_squares"


def test_one_dtype_map():
    import metarobo.optimize
    import metarobo.surrogate.experiment

    assert metarobo.surrogate.experiment.DTYPES is DTYPES
    assert not hasattr(metarobo.optimize, "_DTYPES")
    with pytest.raises(ConfigError, match=re.escape("simulation.dtype: must be one of 'float64', 'float32'")):
        simulation_section({"simulation": {"dtype": "float16"}})


def test_a_file_design_without_a_path_is_one_clear_error():
    """Found by the slow fuzz run (a shipped config with ``design.path`` dropped): a KeyError before."""
    from metarobo.scene import scene_from_config

    with pytest.raises(ConfigError, match="design: type file needs a path"):
        scene_from_config({"grid": {"n_cols": 3, "n_rows": 2}, "design": {"type": "file"}, "clamps": ["top_left"]})
