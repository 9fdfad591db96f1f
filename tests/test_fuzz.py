"""Fuzzing the command line with hypothesis: mutated shipped configs (keys dropped or renamed,
values of the wrong type, NaN, negative, huge), random designs, random schedules and random files,
all fed to ``metarobo.cli.main`` in-process.

Properties: no traceback escapes (a run ends in success or in exit code 2 with one line on
stderr naming the problem), and no NaN escapes ``simulate`` (result.json values are finite, or the
run is refused).

The default suite runs a few examples of each (deterministic, a few seconds); ``-m slow`` runs
:data:`SLOW_EXAMPLES` random ones each. Values that set a run's length (grid size, drive
frequency, periods, steps) are drawn from small positive ranges when they are valid numbers, and
the fuzzed runs refuse more than :data:`FUZZ_MAX_STEPS` steps: the properties are about what the
commands accept, not about how long a valid long run takes.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import metarobo.simulate
from metarobo.cli import main
from metarobo.geometry import rotating_squares

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
FAST = settings(max_examples=4, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
SLOW_EXAMPLES = 300
SLOW = settings(max_examples=SLOW_EXAMPLES, deadline=None, database=None, suppress_health_check=list(HealthCheck))
#: steps a fuzzed run may take (a run asking for more is refused with a SimulationError)
FUZZ_MAX_STEPS = 20_000

#: a tiny scene config: 3 x 2 blocks, one period at 40 Hz
SCENE = {
    "grid": {"n_cols": 3, "n_rows": 2},
    "design": {"type": "rotating_squares", "angle_deg": 15, "spacing_mm": 15, "hinge_ratio": 0.15},
    "material": {"stiffness": "dynamic", "areal_density": 6.18e-9},
    "effects": ["hinges", {"type": "ground_damping", "zeta": 0.05}, "contact"],
    "clamps": ["bottom_left", {"block": "bottom_right", "dofs": ["x", "y"]}],
    "drives": [{"block": "bottom_middle", "direction_deg": 90, "signal": {"type": "raised_cosine", "frequency_hz": 40.0, "amplitude_mm": 1.0}}],
    "endeffector": "top_right",
    "simulation": {"n_periods": 1, "n_out": 12, "cfl": 0.5},
}
#: keys whose valid values set the run's length: (low, high) of the valid range drawn
LENGTH_KEYS = {"n_cols": (1, 4), "n_rows": (1, 3), "n_periods": (0.5, 2), "n_out": (2, 40), "t_end_s": (1e-3, 0.05), "frequency_hz": (20, 200),
               "maxeval": (1, 3), "n_points": (3, 12), "frequency_scan": (0, 0), "scan_starts": (1, 1), "dt_s": (1e-6, 1e-4),
               "duration_s": (1e-3, 0.05)}

WRONG = st.one_of(
    st.none(), st.booleans(), st.text(max_size=6), st.sampled_from(["1e3", "nan", "", "x"]),
    st.integers(-10**30, 10**30), st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, 1e300, -1e300, 1e-300]),
    st.lists(st.integers(-3, 3), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)
#: a mutation: (which place, what to do, the new value or name)
MUTATIONS = st.lists(st.tuples(st.integers(0, 10**6), st.sampled_from(["drop", "rename", "value", "value"]), WRONG), min_size=1, max_size=3)


def _places(node, prefix=()) -> list[tuple]:
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        if isinstance(k, str) and k.startswith("_"):
            continue
        out.append((*prefix, k))
        out += _places(v, (*prefix, k))
    return out


def _bounded(key, value):
    """A valid number for a length key is drawn into its small range; anything else stays."""
    if key in LENGTH_KEYS and isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0:
        lo, hi = LENGTH_KEYS[key]
        v = lo + (abs(value) % 1.0) * (hi - lo)
        return int(round(v)) if isinstance(lo, int) else v
    return value


def mutate(cfg: dict, mutations) -> dict:
    """``cfg`` with each mutation applied to the place it picks (among the places left)."""
    cfg = copy.deepcopy(cfg)
    for pick, op, value in mutations:
        places = _places(cfg)
        if not places:
            break
        place = places[pick % len(places)]
        parent = cfg
        for k in place[:-1]:
            parent = parent[k]
        key = place[-1]
        if op == "drop" and key in (*LENGTH_KEYS, "grid", "simulation"):  # the default is a longer run (13 x 7 blocks)
            op = "rename"
        if op == "drop":
            del parent[key]
        elif op == "rename" and isinstance(parent, dict):
            parent[f"{key}{value}" if isinstance(value, str) and value else f"{key}_"] = parent.pop(key)
        else:
            parent[key] = _bounded(key, value)
    return cfg


def run_cli(argv: list[str]) -> tuple[int, str]:
    """Exit code and stderr of ``metarobo ARGV`` in this process; any other exception escapes."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = main(argv)
    except SystemExit as exc:  # argparse
        rc = exc.code
    return rc, err.getvalue()


def assert_clean(rc: int, err: str, verb: str) -> None:
    """Success, or exit code 2 with one line naming the problem (progress lines aside)."""
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith(("simulating ", "[ WARN"))]
    event(f"{verb}: exit {rc}")
    assert rc in (0, 2), f"exit code {rc}: {err}"
    if rc == 2:
        assert len(lines) == 1, f"not one line: {err!r}"
        head = f"metarobo {verb}: error: "
        assert lines[0].startswith(head) and len(lines[0]) > len(head) + 10, lines[0]


#: result.json keys documented as null when there is nothing to report (docs/optimization.md): the
#: verification of a run that never settles on a limit cycle
NULLABLE = {"limit_cycle_period", "cost_limit_cycle_mm", "limit_cycle_period_half_step", "cost_limit_cycle_half_step_mm"}


def assert_finite_result(out: Path) -> None:
    """Every number in ``out/result.json`` is finite (non-finite floats are written as null); only
    the :data:`NULLABLE` keys may be null."""
    def walk(v, key=None):
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, k)
        elif isinstance(v, list):
            for x in v:
                walk(x, key)
        elif v is None:
            assert key in NULLABLE, f"null {key!r} in {out / 'result.json'}"
        else:
            assert not isinstance(v, float) or math.isfinite(v), f"non-finite {key!r} in {out / 'result.json'}"
    walk(json.loads((out / "result.json").read_text()))


@pytest.fixture(autouse=True)
def _bounded_runs(monkeypatch):
    monkeypatch.setattr(metarobo.simulate, "MAX_STEPS", FUZZ_MAX_STEPS)


def _simulate(cfg: dict, tmp: Path) -> None:
    path = tmp / "scene.yaml"
    path.write_text(yaml.safe_dump(cfg))
    rc, err = run_cli(["simulate", str(path), "--out", str(tmp / "out"), "--no-animation"])
    assert_clean(rc, err, "simulate")
    if rc == 0:
        assert_finite_result(tmp / "out")


def _optimisation_config() -> dict:
    """A tiny optimisation config: 4 x 3 blocks, two periods at 80 Hz, two MMA evaluations."""
    return {**copy.deepcopy(SCENE), "grid": {"n_cols": 4, "n_rows": 3}, "clamps": ["top_right"],
            "drives": [{"block": "top_left", "signal": {"type": "raised_cosine", "frequency_hz": 80.0, "amplitude_mm": 2.0}}],
            "endeffector": "lower_right", "target": {"type": "ellipse", "ra_mm": 0.5, "rb_mm": 0.25, "n_points": 6},
            "simulation": {"n_periods": 2, "cfl": 0.5}, "optimizer": {"maxeval": 2, "max_shift_mm": 1.0}}


def _optimize(cfg: dict, cli: bool) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "opt.yaml"
        path.write_text(yaml.safe_dump(cfg))
        if cli:
            rc, err = run_cli(["optimize", str(path), "--out", str(Path(tmp) / "out"), "--quiet"])
            assert_clean(rc, err, "optimize")
            if rc == 0:
                assert_finite_result(Path(tmp) / "out")
            return
        from metarobo.config import load_checked
        from metarobo.errors import UserError
        from metarobo.optimize import problem_from_config

        with contextlib.suppress(*UserError):  # building the problem: refused in one line, or built
            problem_from_config(load_checked(path, "optimisation"))


def _design(shape_pick: int, scale: float, holes: list[int], tmp: Path) -> Path:
    """A design file: the 3 x 2 rotating squares moved by up to ``scale`` mm per coordinate, with
    NaN at ``holes``, or an array of another shape."""
    base = rotating_squares(3, 2).corners.numpy().reshape(2, 3, 4, 2)
    rng = np.random.default_rng(shape_pick)
    arr = base + scale * rng.uniform(-1, 1, base.shape)
    flat = arr.reshape(-1)
    for h in holes:
        flat[h % flat.size] = math.nan
    arr = flat.reshape(base.shape)
    if shape_pick % 5 == 4:
        arr = arr.reshape(-1)[: max(1, shape_pick % flat.size)]
    path = tmp / "design.npy"
    np.save(path, arr)
    return path


def _simulate_design(shape_pick: int, scale: float, holes: list[int]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        _design(shape_pick, scale, holes, Path(tmp))
        _simulate({**copy.deepcopy(SCENE), "design": {"type": "file", "path": "design.npy"}}, Path(tmp))


def _schedule(cfg: dict, cli: bool) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "schedule.yaml"
        path.write_text(yaml.safe_dump(cfg))
        if cli:
            rc, err = run_cli(["replay", str(path), "--dry-run", "--log", str(Path(tmp) / "run.mcap")])
            assert_clean(rc, err, "replay")
            return
        from metarobo.errors import UserError
        from metarobo.hardware.limits import XLA_5_55_1250
        from metarobo.hardware.replay import load_schedule

        with contextlib.suppress(*UserError):
            load_schedule(path)[0].validate(XLA_5_55_1250)


#: verbs that read one file, and how to call them on it (``{f}`` the file, ``{o}`` an output folder)
FILE_VERBS = [
    ("simulate", ["simulate", "{f}.yaml", "--out", "{o}", "--no-animation"]),
    ("modes", ["modes", "{f}.toml"]),
    ("optimize", ["optimize", "{f}.yaml", "--out", "{o}", "--quiet"]),
    ("calibrate", ["calibrate", "static", "{f}.yaml", "--out", "{o}"]),
    ("calibrate", ["calibrate", "dynamic", "{f}.yaml", "--out", "{o}"]),
    ("replay", ["replay", "{f}.yaml", "--dry-run", "--log", "{o}.mcap"]),
    ("log", ["log", "inspect", "{f}.mcap"]),
    ("surrogate", ["surrogate", "generate", "{f}.yaml", "--out", "{o}"]),
    ("train-policy", ["train-policy", "{f}.yaml", "--out", "{o}"]),
    ("multigait", ["multigait", "{f}.yaml", "--out", "{o}"]),
    ("walker-floor", ["walker-floor", "{f}.yaml", "--out", "{o}"]),
    ("export", ["export", "{f}.npy", "--out", "{o}"]),
    ("export", ["export", "{f}.csv", "--out", "{o}"]),
    ("track", ["track", "{f}.mp4", "--out", "{o}", "--no-overlay"]),
]
FILE_BYTES = st.one_of(st.binary(max_size=300), st.text(max_size=200).map(str.encode),
                       st.sampled_from([b"", b"grid: 3\n", b"- 1\n- 2\n", b"a: [1, 2\n", b"\x93NUMPY\x01\x00", b"block,col\n1,x\n", b"\x89MCAP0\r\n"]))


def _random_file(data: bytes, pick: int) -> None:
    verb, argv = FILE_VERBS[pick % len(FILE_VERBS)]
    with tempfile.TemporaryDirectory() as tmp:
        stem = Path(tmp) / "input"
        args = [a.format(f=stem, o=Path(tmp) / "out") for a in argv]
        Path(next(a for a in args if a.startswith(str(stem)))).write_bytes(data)
        rc, err = run_cli(args)
        assert_clean(rc, err, verb)


def _scene_mutations(mutations) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        _simulate(mutate(SCENE, mutations), Path(tmp))


def _schedule_config() -> dict:
    cfg = yaml.safe_load((EXPERIMENTS / "schedule_example.yaml").read_text())
    for seg in cfg["segments"]:
        seg["duration_s"] = 0.02
    return cfg


#: shipped configs and the reader of their kind (building everything the command would, no run)
SHIPPED_KINDS = {"demo_small": "experiment", "bench_13x7": "experiment", "figure8_small": "optimisation", "walker_velocity": "optimisation",
                 "multigait": "multigait", "surrogate_multigait": "surrogate", "walker_ppo": "policy", "schedule_example": "schedule",
                 "calibrate_dynamic": "calibration_dynamic"}


def _read(kind: str, path: Path) -> None:
    from metarobo.config import load_checked, simulation_section
    from metarobo.hardware.replay import load_schedule
    from metarobo.multigait import search_settings
    from metarobo.optimize import problem_from_config
    from metarobo.scene import scene_from_config
    from training.dataset import load_experiment
    from training.policy import PolicyConfig

    if kind == "surrogate":
        load_experiment(path)
    elif kind == "schedule":
        load_schedule(path)
    elif kind == "policy":
        PolicyConfig.from_dict(load_checked(path, kind))
    else:
        cfg = load_checked(path, kind)
        scene = scene_from_config(cfg)
        if kind == "experiment":
            simulation_section(cfg, "simulate").simulate_args(scene)
        elif kind in ("optimisation", "multigait"):
            problem_from_config(cfg)
            if kind == "multigait":
                search_settings(cfg)


def _shipped(pick: int, mutations) -> None:
    from metarobo.errors import UserError

    name = sorted(SHIPPED_KINDS)[pick % len(SHIPPED_KINDS)]
    cfg = yaml.safe_load((EXPERIMENTS / f"{name}.yaml").read_text())
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{name}.yaml"
        path.write_text(yaml.safe_dump({**mutate(cfg, mutations), "_base_dir": str(EXPERIMENTS)}))  # its relative paths hold
        try:
            _read(SHIPPED_KINDS[name], path)
            event(f"{name}: read")
        except UserError as exc:
            event(f"{name}: refused ({type(exc).__name__})")


DESIGNS = (st.integers(0, 10**6), st.floats(0, 20), st.lists(st.integers(0, 47), max_size=2))
#: (name, strategies, the default suite's check, the long run's check, its share of SLOW_EXAMPLES)
PROPERTIES = [
    ("shipped_configs_read_or_refused", (st.integers(0, 10**6), MUTATIONS), _shipped, _shipped, 1.0),
    ("scene_configs_simulate_or_refused", (MUTATIONS,), _scene_mutations, _scene_mutations, 1.0),
    ("optimisation_configs", (MUTATIONS,), lambda m: _optimize(mutate(_optimisation_config(), m), cli=False),
     lambda m: _optimize(mutate(_optimisation_config(), m), cli=True), 0.2),
    ("random_designs", DESIGNS, _simulate_design, _simulate_design, 1.0),
    ("schedules", (MUTATIONS,), lambda m: _schedule(mutate(_schedule_config(), m), cli=False),
     lambda m: _schedule(mutate(_schedule_config(), m), cli=True), 0.2),
    ("random_files", (FILE_BYTES, st.integers(0, 10**6)), _random_file, _random_file, 1.0),
]
#: examples of each property in the default suite (the files one: two per verb)
FAST_EXAMPLES = {"shipped_configs_read_or_refused": len(SHIPPED_KINDS), "random_files": 2 * len(FILE_VERBS)}


@pytest.mark.parametrize("name, strategies, check", [p[:3] for p in PROPERTIES], ids=[p[0] for p in PROPERTIES])
def test_fuzz(name, strategies, check):
    settings(FAST, max_examples=FAST_EXAMPLES.get(name, FAST.max_examples))(given(*strategies)(check))()


@pytest.mark.slow
@pytest.mark.parametrize("strategies, check, share", [(p[1], p[3], p[4]) for p in PROPERTIES], ids=[p[0] for p in PROPERTIES])
def test_fuzz_long(strategies, check, share):
    settings(SLOW, max_examples=round(share * SLOW_EXAMPLES))(given(*strategies)(check))()
