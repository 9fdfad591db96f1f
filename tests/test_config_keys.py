"""The strict config-key check: every shipped config passes, typos fail naming file, key and the
right key; the schema follows the readers' settings classes and docs/config.md lists every key."""

from __future__ import annotations

import copy
import dataclasses
import re
from pathlib import Path

import pytest
import yaml
from conftest import SHIPPED_KIND as KIND

from metarobo.actuation import Clamp, PrescribedMotion, Strut
from metarobo.calibrate import DYNAMIC_PARAMETERS, StaticSpecimen
from metarobo.cli import main
from metarobo.config import ANY_KEYS, KINDS, WALKER_ENV, Either, Leaf, Typed, check_keys
from metarobo.effects import EFFECTS
from metarobo.errors import ConfigError
from metarobo.hardware.replay import Segment
from metarobo.multigait import SurrogateSearchSettings
from metarobo.optimize import OPTIMIZER_SIMULATION_KEYS, ConstraintSettings, OptimizerSettings
from metarobo.scene import load_config
from metarobo.signals import SIGNALS

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"
SCENE_BASED = ("scene", "optimisation", "multigait", "calibration_dynamic", "experiment")


def test_every_shipped_config_passes_its_kind():
    paths = sorted(EXPERIMENTS.glob("*.yaml")) + sorted(EXPERIMENTS.glob("rules/*.yaml"))  # the rules studies too
    assert len(paths) >= 25 and set(KIND) <= {p.stem for p in paths}
    for path in paths:
        kind = KIND.get(path.stem, "optimisation")
        cfg = load_config(path)
        check_keys(cfg, kind, path)
        if kind in SCENE_BASED:
            check_keys(cfg, "experiment", path)  # `simulate` runs the scene of any of them


def _drop(key):
    return lambda c: c.__setitem__(key[1], c.pop(key[0]))


TYPOS = [  # (file, kind, mutation, the key named, the suggestion)
    ("figure8_small", "optimisation", lambda c: c.__setitem__("optimiser", c.pop("optimizer")), "'optimiser'", "optimizer"),
    ("demo_small", "experiment", lambda c: c.__setitem__("endefector", c.pop("endeffector")), "'endefector'", "endeffector"),
    ("demo_small", "experiment", lambda c: c["drives"][0]["signal"].__setitem__("amplitude_m", 1.0), "'drives[0].signal.amplitude_m'", "amplitude_mm"),
    ("figure8_small", "optimisation", lambda c: c["effects"][1].__setitem__("zetaa", 0.1), "'effects[1].zetaa'", "zeta"),
    ("figure8_small", "optimisation", lambda c: c["optimizer"]["constraints"].__setitem__("min_edge", 3), "'optimizer.constraints.min_edge'", "min_edge_mm"),
    ("figure8_small", "optimisation", lambda c: c["optimizer"].__setitem__("bounds", {"frequency": [40, 120]}), "'optimizer.bounds.frequency'", "frequency_hz"),
    ("walker", "optimisation", lambda c: c["struts"][0].__setitem__("pinned_midpont", True), "'struts[0].pinned_midpont'", "pinned_midpoint"),
    ("walker_velocity", "optimisation", lambda c: c["velocity"].__setitem__("n_cycle", 4), "'velocity.n_cycle'", "n_cycles"),
    ("multigait", "multigait", lambda c: c["search"]["surrogate_assisted"].__setitem__("n_screens", 9), "'search.surrogate_assisted.n_screens'", "n_screen"),
    ("calibrate_dynamic", "calibration_dynamic", lambda c: c["synthetic"].__setitem__("fsp", 100), "'synthetic.fsp'", "fps"),
    ("calibrate_static", "calibration_static", lambda c: c["specimen"].__setitem__("n_col", 4), "'specimen.n_col'", "n_cols"),
    ("surrogate_multigait", "surrogate", lambda c: c["training"].__setitem__("max_epoch", 3), "'training.max_epoch'", "max_epochs"),
    ("surrogate_walker_velocity", "surrogate", lambda c: c["search"].__setitem__("n_verfy", 3), "'search.n_verfy'", "n_verify"),
    ("walker_ppo", "policy", lambda c: c["env"].__setitem__("control_period", 0.02), "'env.control_period'", "control_period_s"),
    ("schedule_example", "schedule", lambda c: c["segments"][1].__setitem__("waveforme", "sine"), "'segments[1].waveforme'", "waveform"),
]


@pytest.mark.parametrize("name, kind, mutate, key, right", TYPOS, ids=[t[3] for t in TYPOS])
def test_typo_fails_naming_file_key_and_the_right_key(name, kind, mutate, key, right):
    path = EXPERIMENTS / f"{name}.yaml"
    cfg = copy.deepcopy(load_config(path))
    mutate(cfg)
    with pytest.raises(ConfigError) as err:
        check_keys(cfg, kind, path)
    msg = str(err.value)
    assert msg == f"{path}: {key.strip(chr(39))}: unknown key (did you mean {right!r}?)", msg


@pytest.mark.parametrize("mutate, message", [
    (lambda c: c["effects"].append("contactt"), "effects[3]: unknown type 'contactt' (did you mean 'contact'?)"),
    (lambda c: c["target"].__setitem__("type", "elipse"), "target.type: unknown type 'elipse' (did you mean 'ellipse'?)"),
    (lambda c: c["target"].__setitem__("type", ["figure8"]), "target.type: unknown type ['figure8']"),
    (lambda c: c.__setitem__("grid", None), "grid: must be a mapping, got None (leave the key out for its defaults)"),
    (lambda c: c.__setitem__("drives", {"block": 1}), "drives: must be a list, got {'block': 1}"),
    (lambda c: c.__setitem__("clamps", ["top_right", {"blok": 3}]), "clamps[1].blok: unknown key (did you mean 'block'?)"),
    (lambda c: c.__setitem__(7, 1), "7: unknown key; allowed in the top level: grid, design"),
    (lambda c: c["effects"].append({"zeta": 0.1}), "effects[3]: needs a type: one of hinges, ground_damping"),
])
def test_wrong_types_and_shapes_fail_in_one_line(mutate, message):
    path = EXPERIMENTS / "figure8_small.yaml"
    cfg = copy.deepcopy(load_config(path))
    mutate(cfg)
    with pytest.raises(ConfigError, match=re.escape(message)):
        check_keys(cfg, "optimisation", path)
    with pytest.raises(ConfigError, match=re.escape("the config must be a mapping, got [1, 2]")):
        check_keys([1, 2], "scene", path)


def test_numbers_yaml_reads_as_text_become_numbers_and_nan_is_refused():
    path = EXPERIMENTS / "demo_small.yaml"
    cfg = yaml.safe_load("effects: [hinges, {type: ground_damping, zeta: 1e-2}]\ngrid: {n_cols: 1e1, n_rows: 4}\n")
    check_keys(cfg, "scene", path)
    assert cfg["effects"][1]["zeta"] == 0.01 and cfg["grid"]["n_cols"] == 10 and isinstance(cfg["grid"]["n_cols"], int)
    with pytest.raises(ConfigError, match=re.escape("effects[0].zeta: must be a finite number >= 0, got nan")):
        check_keys({"effects": [{"type": "ground_damping", "zeta": "nan"}]}, "scene", path)
    with pytest.raises(ConfigError, match=re.escape("grid.n_rows: must be an integer >= 1 <= 1000, got 2.5")):
        check_keys({"grid": {"n_rows": 2.5}}, "scene", path)
    with pytest.raises(ConfigError, match=re.escape("simulation.cfl: must be a positive finite number, got -1")):
        check_keys({"simulation": {"cfl": -1}}, "scene", path)


def _write_typo(tmp_path: Path, name: str, mutate) -> Path:
    cfg = yaml.safe_load((EXPERIMENTS / f"{name}.yaml").read_text())
    mutate(cfg)
    path = tmp_path / f"{name}.yaml"  # its relative data paths point nowhere: the check comes first
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.mark.parametrize("argv, name, mutate, typo", [
    (["simulate"], "demo_small", _drop(("endeffector", "endefector")), "endefector"),
    (["optimize"], "figure8_small", _drop(("optimizer", "optimiser")), "optimiser"),
    (["modes"], "demo_small", _drop(("grid", "gird")), "gird"),
    (["calibrate", "static"], "calibrate_static", _drop(("truth", "truht")), "truht"),
    (["walker-floor"], "walker_floor", _drop(("velocity", "velocty")), "velocty"),
    (["train-policy"], "walker_ppo", _drop(("n_envs", "n_env")), "n_env"),
])
def test_cli_verbs_refuse_a_typo_before_any_work(tmp_path, capsys, argv, name, mutate, typo):
    path = _write_typo(tmp_path, name, mutate)
    out = tmp_path / "out"
    assert main([*argv, str(path), "--out", str(out)] if argv[0] != "modes" else [*argv, str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and re.search(rf"{re.escape(str(path))}:\d+: {typo}: unknown key \(did you mean", err), err
    assert not out.exists()


def test_replay_checks_the_schedule(tmp_path, capsys):
    path = tmp_path / "s.yaml"
    path.write_text("moving_mass_g: 20\nsegment:\n  - {frequency_hz: 14, amplitude_mm: 2.0, duration_s: 1.0}\n")
    assert main(["replay", str(path), "--dry-run", "--log", str(tmp_path / "run.mcap")]) == 2
    assert f"{path}:2: segment: unknown key (did you mean 'segments'?)" in capsys.readouterr().err


def _fields(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls) if f.init}


def test_schema_follows_the_settings_classes_of_the_readers():
    scene, opt = KINDS["scene"], KINDS["optimisation"]
    assert {n: set(v) for n, v in scene["effects"][0].variants.items()} == {n: _fields(c) for n, c in EFFECTS.items()}
    assert {n: set(v) for n, v in scene["drives"][0]["signal"].variants.items()} == {
        n: _fields(c) | ({"file"} if n == "sampled" else set()) for n, c in SIGNALS.items()}
    assert set(scene["drives"][0]) == _fields(PrescribedMotion)
    assert set(scene["struts"][0]) == _fields(Strut)
    assert set(scene["clamps"][0].mapping) == _fields(Clamp)
    assert OPTIMIZER_SIMULATION_KEYS <= set(scene["simulation"])
    assert set(opt["optimizer"]) == (_fields(OptimizerSettings) - {"frequency_bounds_hz", "amplitude_bounds_mm"}) | {"bounds"}
    assert set(opt["optimizer"]["constraints"]) == _fields(ConstraintSettings)
    assert set(KINDS["multigait"]["search"]["surrogate_assisted"]) == _fields(SurrogateSearchSettings)
    from metarobo.config import PATH_SEARCH
    from metarobo.search import SearchSettings, Stage
    assert set(PATH_SEARCH) == _fields(SearchSettings) and set(PATH_SEARCH["stages"][0]) == _fields(Stage)
    assert set(KINDS["calibration_dynamic"]["fit"]["initial"]) == set(DYNAMIC_PARAMETERS)
    assert set(KINDS["calibration_static"]["specimen"]) == _fields(StaticSpecimen)
    assert set(KINDS["schedule"]["segments"][0]) == _fields(Segment)
    from envs.walker import WalkerSettings
    from training.dataset import DatasetConfig
    from training.policy import PolicyConfig
    from training.rllib import RLlibConfig
    from training.surrogate import TrainSettings

    assert set(KINDS["surrogate"]["dataset"]) == _fields(DatasetConfig)
    assert set(KINDS["surrogate"]["training"]) == _fields(TrainSettings)
    from metarobo.walker_surrogate import WalkerSurrogateSettings
    assert set(KINDS["surrogate"]["search"]) == _fields(WalkerSurrogateSettings)
    assert set(KINDS["policy"]) == _fields(PolicyConfig)
    assert set(KINDS["rllib"]) == _fields(RLlibConfig)
    assert set(WALKER_ENV) - {"config", "floor", "cache_dir", "model"} == _fields(WalkerSettings)


def _keys(schema) -> set[str]:
    """Every key name anywhere in a schema (types included)."""
    if isinstance(schema, Either):
        return _keys(schema.mapping)
    if isinstance(schema, list):
        return _keys(schema[0])
    if isinstance(schema, Typed):
        return set(schema.variants) | {"type"} | {k for v in schema.variants.values() for k in _keys(v)}
    if isinstance(schema, dict):
        return set(schema) | {k for v in schema.values() for k in _keys(v)}
    assert schema is None or schema == ANY_KEYS or isinstance(schema, Leaf)
    return set()


def test_docs_list_every_key():
    text = (ROOT / "docs" / "config.md").read_text()
    missing = sorted(k for kind in KINDS.values() for k in _keys(kind) if f"`{k}`" not in text)
    assert not missing, f"docs/config.md does not mention {missing}"
    assert all(f"`{kind}`" in text for kind in KINDS)
