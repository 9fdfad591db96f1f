"""One config, parsed once: reading a config file (with the line of every key), the strict check
of every key per file kind, the typed sections the readers share and every default of those
sections, in one place.

* :func:`read_config` reads a YAML (or TOML) file into a mapping and the line of every key and
  list item (``{"simulation.n_periods": 23, "drives[0].signal": 31}``, from yaml's node marks);
* :func:`load` reads and checks a file of one kind (:data:`KINDS`) and returns a
  :class:`ConfigFile` (path, kind, the checked mapping, the lines), the one parse a command hands
  to the code that uses it; :func:`load_checked` is its mapping;
* :func:`check_keys` is the strict check: an unknown key at any level (``optimiser:`` for
  ``optimizer:``, ``endefector:``), a value of the wrong kind (text or NaN where a number belongs,
  a negative step, a fractional count) or a section of the wrong shape is one
  :class:`~metarobo.errors.ConfigError` line naming the file, the line, the dotted key and the
  closest allowed key::

      experiments/figure8.yaml:23: simulation.n_perods: unknown key (did you mean 'n_periods'?)

  Keys starting with ``_`` are the loader's (``_base_dir``). What each key means, its units and
  default: ``docs/config.md``;
* :class:`SimulationSection` is the ``simulation:`` section, with its defaults per use
  (:data:`SIMULATION_DEFAULTS`: plain simulation, optimisation scoring, the walker's floor study
  differ only in ``n_periods``), :data:`DTYPES` the one dtype map, :data:`DESIGN_DEFAULTS` and
  :data:`GRID_DEFAULTS` the start design's and :data:`VELOCITY_DEFAULTS` the ``velocity:``
  section's defaults. The Xeryon XLA-5 limits are :data:`metarobo.hardware.limits.XLA_5_55_1250`.

A schema is a plain tree:

* ``None``: any value (its reader checks it);
* a :class:`Leaf`: a number, count, flag, text or block of the stated range;
* a dict: a mapping with (a subset of) these keys, each value checked by its sub-schema;
* a one-item list ``[item]``: a list whose entries follow ``item``;
* :data:`ANY_KEYS`: a mapping with keys of its own (block ids, test names, keyword arguments);
* :class:`Either`: a leaf, or a mapping checked by its schema;
* :class:`Typed`: a mapping whose ``type`` key (or a plain string naming the type) picks the keys.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomllib
import torch
import yaml

from metarobo.errors import ConfigError
from metarobo.options import Checks, Gradient, SaveAt, Solver

__all__ = [
    "ANY_KEYS", "DEFAULT_DESIGN_TYPE", "DESIGN_DEFAULTS", "DTYPES", "GRID_DEFAULTS", "KINDS", "SIMULATION_DEFAULTS", "VELOCITY_DEFAULTS",
    "ConfigFile", "Either", "Leaf", "RotatingSquaresSection", "SimulationSection", "Typed", "VelocitySection", "check_keys", "design_type", "load",
    "load_checked", "read_config", "simulation_section", "torch_dtype",
]

#: a mapping whose keys are data, not names (checked by its reader)
ANY_KEYS = "any keys"


@dataclass(frozen=True)
class Leaf:
    """A plain value. ``kind``: ``number`` (finite real), ``integer``, ``flag`` (true/false),
    ``text``, ``choice`` (one of ``choices``, of the same type), ``block`` (id, [col, row] or name)
    or ``numbers`` (a list of finite reals, of ``length`` if given). Numbers and integers lie in [``low``, ``high``] and above ``above``;
    text is one of ``choices`` if given. ``null``: None is allowed too (the reader's default or
    "off"); ``per_block``: a number may also be a list of numbers (one per block or hinge);
    ``unit``: named in the message."""

    kind: str
    low: float | None = None
    above: float | None = None
    high: float | None = None
    choices: tuple = ()
    length: int | None = None
    null: bool = False
    per_block: bool = False
    unit: str = ""

    def problem(self, value: Any) -> str | None:
        """What is wrong with ``value`` (a phrase completing "must be ..."), or None."""
        if value is None and self.null:
            return None
        if self.per_block and isinstance(value, list) and value and all(self._number(v) is None for v in value):
            return None
        if self.kind in ("number", "integer"):
            return self._number(value)
        if self.kind == "flag":
            return None if isinstance(value, bool) else "true or false"
        if self.kind == "text":
            if not isinstance(value, str):
                return "text" + (f": one of {', '.join(map(repr, self.choices))}" if self.choices else "")
            if self.choices and value not in self.choices:
                close = difflib.get_close_matches(value, self.choices, n=1, cutoff=0.6)
                return f"one of {', '.join(map(repr, self.choices))}" + (f" (did you mean {close[0]!r}?)" if close else "")
            return None
        if self.kind == "choice":
            ok = any(value == c and type(value) is type(c) for c in self.choices)
            return None if ok else f"one of {', '.join(map(repr, self.choices))}"
        if self.kind == "block":
            ok = (isinstance(value, int) and not isinstance(value, bool)) or isinstance(value, str) or (
                isinstance(value, list) and len(value) == 2 and all(isinstance(v, int) and not isinstance(v, bool) for v in value))
            return None if ok else "a block: an id, [col, row] (integers) or a name"
        if not isinstance(value, list) or not all(_real(v) and math.isfinite(v) for v in value):
            return "a list of finite numbers" + (f" (length {self.length})" if self.length else "")
        if self.length is not None and len(value) != self.length:
            return f"a list of {self.length} numbers"
        return None

    def _number(self, value: Any) -> str | None:
        whole = self.kind == "integer"
        positive = self.above == 0 and self.low is None
        what = ("a positive " if positive else "an " if whole else "a ") + ("integer" if whole else "finite number")
        bounds = [f">= {self.low:g}" if self.low is not None else "", f"> {self.above:g}" if self.above is not None and not positive else "",
                  f"<= {self.high:g}" if self.high is not None else "", f"({self.unit})" if self.unit else ""]
        what += "".join(f" {b}" for b in bounds if b)
        if not _real(value) or not math.isfinite(value) or (whole and value != int(value)):
            return what
        if (self.low is not None and value < self.low) or (self.above is not None and not value > self.above) or (
                self.high is not None and value > self.high):
            return what
        return None


def _real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numeric_text(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _opt(leaf: Leaf) -> Leaf:
    return dataclasses.replace(leaf, null=True)


def _choice(*names: str) -> Leaf:
    return Leaf("text", choices=names)


NUM = Leaf("number")
POS = Leaf("number", above=0)
NONNEG = Leaf("number", low=0)
FRACTION = Leaf("number", low=0, high=1)
COUNT = Leaf("integer", low=1)
INDEX = Leaf("integer", low=0)
FLAG = Leaf("flag")
TEXT = Leaf("text")
BLOCK = Leaf("block")
NUMBERS = Leaf("numbers")
PAIR = Leaf("numbers", length=2)
#: an effect parameter: one number or one per block/hinge
PARAM = dataclasses.replace(NUM, per_block=True)
POS_PARAM = dataclasses.replace(POS, per_block=True)
NONNEG_PARAM = dataclasses.replace(NONNEG, per_block=True)
#: blocks along one grid axis, and output times: beyond these the arrays alone exhaust the memory
GRID_AXIS = Leaf("integer", low=1, high=1000)
N_OUT = Leaf("integer", low=2, high=10**7)


@dataclass(frozen=True)
class Either:
    """A plain value checked by ``leaf``, or a mapping with the keys of ``mapping``."""

    leaf: Leaf
    mapping: dict


@dataclass(frozen=True)
class Typed:
    """A mapping whose ``type`` (``default`` when absent; None: required) selects its keys among
    ``variants`` (type name -> keys besides ``type``); a plain string is the type name alone."""

    default: str | None
    variants: dict


PERIODIC_SIGNAL = {"frequency_hz": POS, "amplitude_mm": NUM}
SIGNAL = Typed("raised_cosine", {
    "raised_cosine": PERIODIC_SIGNAL,
    "sine": PERIODIC_SIGNAL,
    "triangle": PERIODIC_SIGNAL,
    "sampled": {"times_s": NUMBERS, "positions_mm": NUMBERS, "file": TEXT},
})
STIFFNESS = {"k_stretch": dataclasses.replace(POS, unit="N/mm"), "k_shear": dataclasses.replace(POS, unit="N/mm"),
             "k_rot": dataclasses.replace(POS, unit="N*mm/rad")}
FLOOR = {"stiffness_n_mm": POS_PARAM, "delta_mm": POS, "height_mm": _opt(NUM)}
FRICTION = {"mu": NONNEG_PARAM, "slip_velocity_mm_s": POS, "damping_n_s_mm": NONNEG_PARAM}
EFFECTS = Typed(None, {
    "hinges": {"k_stretch": POS_PARAM, "k_shear": POS_PARAM, "k_rot": POS_PARAM},
    "ground_damping": {"zeta": NONNEG_PARAM, "spacing": POS, "c_xy": _opt(NONNEG_PARAM), "c_theta": _opt(NONNEG_PARAM)},
    "relative_damping": {"zeta": NONNEG_PARAM, "spacing": POS, "c_axial": _opt(NONNEG_PARAM), "c_shear": _opt(NONNEG_PARAM),
                         "c_rot": _opt(NONNEG_PARAM)},
    "contact": {"k_contact": _opt(POS_PARAM), "min_angle_deg": NUM, "cutoff_angle_deg": NUM, "delta": POS},
    "block_contact": {"stiffness_n_mm": dataclasses.replace(POS, unit="N/mm"), "delta_mm": dataclasses.replace(POS, unit="mm"),
                      "reach_mm": dataclasses.replace(POS, unit="mm")},
    "gravity": {"g_mm_s2": PARAM, "direction_deg": NUM},
    "floor": FLOOR,
    "floor_friction": FRICTION,
})
CURVE = {"n_points": Leaf("integer", low=3, high=10**6), "direction": _choice("ccw", "cw"), "ra_mm": NUM, "rb_mm": NUM, "phase0": NUM}
TARGET = Typed("figure8", {"figure8": CURVE, "ellipse": CURVE,
                           "file": {"path": TEXT, "n_points": CURVE["n_points"], "direction": CURVE["direction"], "center": FLAG}})
DTYPE = _choice("float64", "float32")

#: the start design when ``design:`` (or its ``type``) is left out (:class:`RotatingSquaresSection`)
DEFAULT_DESIGN_TYPE = "rotating_squares"
SCENE = {
    "grid": {"n_cols": GRID_AXIS, "n_rows": GRID_AXIS},
    "design": Typed(DEFAULT_DESIGN_TYPE, {"rotating_squares": {"angle_deg": NUM, "spacing_mm": POS, "hinge_ratio": NUM}, "file": {"path": TEXT}}),
    "material": {"stiffness": Either(TEXT, STIFFNESS), "areal_density": POS, "added_mass": ANY_KEYS},
    "effects": [EFFECTS],
    "clamps": [Either(BLOCK, {"block": BLOCK, "dofs": [Leaf("choice", choices=(0, 1, 2, "x", "y", "theta"))]})],
    "drives": [{"block": BLOCK, "signal": SIGNAL, "direction_deg": NUM, "lateral": _choice("fixed", "free"), "rotation_fixed": FLAG}],
    "struts": [{"block_a": BLOCK, "block_b": BLOCK, "signal": SIGNAL, "pinned_midpoint": FLAG, "actuator_mass": NONNEG}],
    "endeffector": _opt(BLOCK),
    "simulation": {
        "t_end_s": POS, "n_periods": POS, "n_out": N_OUT, "solver": TEXT, "dt_s": _opt(POS), "cfl": POS, "rtol": POS, "atol": POS,
        "adjoint": FLAG, "dtype": DTYPE, "device": TEXT, "checkpoint": FLAG, "compile": FLAG,
        "backend": _choice("auto", "native", "torch"), "max_overlap_mm": _opt(NONNEG)},
}
CONSTRAINTS = {
    "min_corner_angle_deg": _opt(NUM), "min_gap_angle_deg": _opt(NUM), "min_separation_mm": _opt(NUM), "min_edge_mm": _opt(NUM),
    "hinge_length_ratio": _opt(PAIR), "actuator": FLAG, "max_speed_mm_s": POS, "max_accel_mm_s2": POS, "tol": NONNEG}
OPTIMIZER = {
    "maxeval": COUNT, "ftol_rel": NONNEG, "xtol_rel": NONNEG, "parametrisation": _choice("free_corners", "bond_shifts"),
    "max_shift_mm": POS, "length_scale_mm": _opt(POS), "optimize_frequency": FLAG, "optimize_amplitude": FLAG,
    "cost": _choice("l2", "phase_free", "fourier"), "frequency_scan": INDEX, "scan_starts": COUNT,
    "bounds": {"frequency_hz": _opt(PAIR), "amplitude_mm": _opt(PAIR)},
    "cost_options": ANY_KEYS, "overlap_penalty": NONNEG,
    "constraints": CONSTRAINTS,
}
#: the global design search before MMA (``metarobo.search.SearchSettings``; its values are checked there)
PATH_SEARCH = {
    "families": {"angle_deg": None, "hinge_ratio": None, "spacing_mm": None}, "n_frequencies": None, "n_amplitudes": None, "free_phase": None,
    "starts": None, "margin_cells": None, "start_maxeval": None, "screen_starts": None, "screen_maxeval": None, "scan_periods": None,
    "screen_amplitude_bands": None, "scan_check_overlap": None,
    "relax": {"bounds": {"frequency_hz": PAIR, "amplitude_mm": PAIR}, "actuator": FLAG},
    "stages": [{"cost": None, "share": None, "target_scale": None, "cost_options": ANY_KEYS, "n_periods": None, "check_overlap": None,
                "overlap_penalty": None}],
}
OPTIMISATION = {
    **SCENE,
    "target": TARGET,
    "conditions": [{"frequency_hz": POS, "amplitude_mm": NUM, "target": TARGET, "weight": NONNEG}],
    "optimizer": OPTIMIZER,
    "search": PATH_SEARCH,
    "velocity": {"n_cycles": COUNT, "forward": NUM},
    "surrogate": TEXT,  # optimize-velocity: the walker-velocity surrogate config of its default, surrogate-assisted search
}
MULTIGAIT = {
    **OPTIMISATION,
    "search": {
        "simulator_only": {"maxeval": COUNT, "global_search": PATH_SEARCH},
        "surrogate_assisted": {
            "checkpoint": TEXT, "surrogate_config": TEXT, "n_screen": COUNT, "n_starts": COUNT, "surrogate_maxeval": COUNT, "trust_mm": POS,
            "n_verify": COUNT, "corrections": INDEX, "correction_trust_mm": NUMBERS, "refine_maxeval": INDEX, "seed": INDEX,
            "smooth_modes": COUNT, "correction_modes": _opt(INDEX), "screen_batch": COUNT, "families": FLAG, "free_phase": FLAG},
    },
}
PARAMETER_NAMES = ("k_stretch", "k_shear", "k_rot", "zeta")
DYNAMIC_PARAMETERS = {"k_stretch": POS, "k_shear": POS, "k_rot": POS, "zeta": NONNEG}
CALIBRATION_DYNAMIC = {
    **SCENE,
    "markers": [BLOCK],
    "data": {"tracks": TEXT, "t0_s": NUM},
    "synthetic": {"t_end_s": POS, "fps": POS, "mm_per_px": POS, "marker_size_mm": POS, "noise_dn": NONNEG, "seed": INDEX, "cfl": POS,
                  "truth": DYNAMIC_PARAMETERS},
    "fit": {"parameters": [_choice(*PARAMETER_NAMES)], "initial": DYNAMIC_PARAMETERS, "method": _choice("gauss_newton", "lbfgs"), "cfl": POS,
            "max_evals": COUNT},
}
CALIBRATION_STATIC = {
    "specimen": {"n_cols": GRID_AXIS, "n_rows": GRID_AXIS, "angle_deg": NUM, "spacing_mm": POS, "hinge_ratio": NUM},
    "tests": ANY_KEYS,
    "data": TEXT,
    "fit": [_choice(*PARAMETER_NAMES[:3])],
    "initial": STIFFNESS,
    "truth": STIFFNESS,
}
SURROGATE = {
    "scene_config": TEXT,
    "dataset": {
        "n_samples": COUNT, "batch_size": COUNT, "seed": INDEX, "frequency_hz": PAIR, "amplitude_mm": PAIR, "angles_deg": NUMBERS,
        "max_perturbation_mm": NONNEG, "smooth_modes": COUNT, "noise_fraction": FRACTION, "history": None, "history_fraction": FRACTION,
        "history_perturbation_mm": NONNEG, "n_periods": COUNT, "n_points": CURVE["n_points"], "dtype": DTYPE,
        "frequency_sampling": _choice("uniform", "van_der_corput"), "constraints": CONSTRAINTS, "hinge_ratios": NUMBERS,
        "spacings_mm": NUMBERS, "max_shift_mm": _opt(POS), "drive": _choice("sampled", "conditions"), "cfl": _opt(POS),
        "quantity": _choice("trajectory", "walker_velocity")},
    "training": {
        "seed": INDEX, "max_epochs": COUNT, "batch_size": COUNT, "lr": POS, "weight_decay": NONNEG, "val_fraction": FRACTION,
        "test_fraction": FRACTION, "channels": COUNT, "n_conv": COUNT, "head_channels": COUNT, "hidden": COUNT},
    "search": {  # metarobo.walker_surrogate.WalkerSurrogateSettings (a walker_velocity surrogate's assisted search)
        "checkpoint": TEXT, "n_screen": COUNT, "n_starts": COUNT, "surrogate_maxeval": COUNT, "trust_mm": POS, "smooth_modes": INDEX,
        "n_verify": COUNT, "refine_maxeval": INDEX, "seed": INDEX, "screen_batch": COUNT},
}
WALKER_ENV = {
    "config": TEXT, "cache_dir": TEXT, "model": _choice("full", "map"), "control_period_s": POS, "episode_time_s": POS, "forward": NUM,
    "smoothness_penalty": NONNEG, "fall_penalty": NONNEG, "frequency_range_hz": PAIR, "amplitude_min_mm": NONNEG, "amplitude_cap_mm": POS,
    "moving_mass_g": POS, "actuator": _choice("ideal", "stage"),
    "floor": {**FLOOR, **FRICTION},
}
POLICY = {
    "algorithm": _choice("ppo", "sac"), "seed": INDEX, "total_timesteps": COUNT, "n_envs": COUNT, "checkpoint_every_steps": COUNT,
    "eval_every_steps": COUNT, "n_eval_episodes": COUNT, "baseline_grid": Leaf("integer", low=2),
    "env": WALKER_ENV,
    "hyperparameters": ANY_KEYS,  # SB3 keyword arguments (optionally per algorithm: ppo, sac)
    "policy_kwargs": ANY_KEYS, "init_policy": TEXT,
}
RLLIB = {  # training.rllib.RLlibConfig
    "seed": INDEX, "iterations": COUNT, "checkpoint_every": COUNT, "env": WALKER_ENV,
    "env_runners": {"num_env_runners": INDEX, "num_envs_per_env_runner": COUNT, "rollout_fragment_length": COUNT},
    "ppo": ANY_KEYS,  # RLlib PPOConfig.training keyword arguments
    "model": ANY_KEYS,  # RLlib DefaultModelConfig fields
}
SCHEDULE = {
    "moving_mass_g": POS,
    "segments": [{"frequency_hz": POS, "amplitude_mm": NONNEG, "duration_s": POS, "waveform": _choice("triangle", "sine")}],
    "signal": {"t_s": NUMBERS, "position_mm": NUMBERS, "csv": TEXT},
    "design": _opt(TEXT),
}


def _union(*schemas: dict) -> dict:
    """Keys allowed by any of ``schemas`` (two mappings under one key are united; otherwise a
    key's sub-schema is the last that has it, unless one of them takes any keys there)."""
    out: dict = {}
    for schema in schemas:
        for key, sub in schema.items():
            old = out.get(key)
            out[key] = ANY_KEYS if ANY_KEYS in (old, sub) else _union(old, sub) if isinstance(old, dict) and isinstance(sub, dict) else sub
    return out


#: file kind -> allowed top-level keys. ``experiment``: any scene-based experiment config (one file
#: serves several commands: ``simulate`` runs the scene of an optimisation or calibration config)
KINDS: dict[str, dict] = {
    "scene": SCENE,
    "optimisation": OPTIMISATION,
    "multigait": MULTIGAIT,
    "calibration_dynamic": CALIBRATION_DYNAMIC,
    "experiment": _union(OPTIMISATION, MULTIGAIT, CALIBRATION_DYNAMIC),
    "calibration_static": CALIBRATION_STATIC,
    "surrogate": SURROGATE,
    "policy": POLICY,
    "rllib": RLLIB,
    "schedule": SCHEDULE,
}


def check_keys(cfg: Any, kind: str, path: str | Path, lines: dict[str, int] | None = None) -> None:
    """Raise :class:`ConfigError` (one line ``path:line: dotted.key: problem``, with the closest
    allowed key) at the first key of ``cfg`` that the schema of ``kind`` (:data:`KINDS`) does not
    allow, at any level, at a value of the wrong kind, and where a section that must be a mapping
    or a list is something else. ``lines``: the line of each dotted key (:func:`read_config`);
    without it the message names the file alone. Numbers that YAML 1.1 reads as text (``1e3``,
    ``1.0e31``: it wants ``1.0e+31``) are turned into numbers in place, as their readers would."""
    if kind not in KINDS:
        raise ValueError(f"unknown config kind {kind!r}; known: {sorted(KINDS)}")
    _check(cfg, KINDS[kind], "", _Source(str(path), lines or {}))


# ---------------------------------------------------------------------------- reading
class _LineLoader(yaml.SafeLoader):
    """yaml's safe loader; :func:`_key_lines` reads the lines off the node tree it composes."""


def _key_lines(node: yaml.Node, at: str, out: dict[str, int]) -> None:
    """The 1-based line of every key (and list item) under ``node``, by dotted path as
    :func:`check_keys` names them (``drives[0].signal.frequency_hz``)."""
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            name = key.value if isinstance(key, yaml.ScalarNode) else "?"
            dotted = f"{at}.{name}" if at else str(name)
            out.setdefault(dotted, key.start_mark.line + 1)
            _key_lines(value, dotted, out)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            out.setdefault(f"{at}[{i}]", item.start_mark.line + 1)
            _key_lines(item, f"{at}[{i}]", out)


def read_config(path: str | Path) -> tuple[dict, dict[str, int]]:
    """A YAML or TOML config file as a mapping (``_base_dir``: its folder) and the line of every
    dotted key (empty for TOML); clear errors for a missing, unreadable or corrupt file."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"config file {path} does not exist")
    if not path.is_file():
        raise ConfigError(f"config {path} is not a file (give a YAML or TOML config file)")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise ConfigError(f"config {path} is not a text file (give a YAML or TOML config file)") from None
    lines: dict[str, int] = {}
    try:
        if path.suffix == ".toml":
            data = tomllib.loads(text)
        else:
            loader = _LineLoader(text)
            try:
                node = loader.get_single_node()
                data = loader.construct_document(node) if node is not None else None
            finally:
                loader.dispose()
            if node is not None:
                _key_lines(node, "", lines)
    except Exception as exc:
        raise ConfigError(f"could not parse {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the config must be a mapping, got {type(data).__name__}")
    data.setdefault("_base_dir", str(path.parent))
    return data, lines


@dataclass(frozen=True)
class ConfigFile:
    """A config file read and checked once: its ``path``, ``kind`` (:data:`KINDS`), the checked
    mapping ``data`` and the ``lines`` of its keys (:meth:`where` a key is)."""

    path: Path
    kind: str
    data: dict
    lines: dict[str, int]

    def where(self, dotted: str) -> str:
        """``path:line`` of ``dotted`` (or of its closest enclosing key), else ``path``."""
        return _Source(str(self.path), self.lines).where(dotted)

    def error(self, dotted: str, problem: str) -> ConfigError:
        """The one-line error ``path:line: dotted: problem``."""
        return ConfigError(f"{self.where(dotted)}: {dotted}: {problem}")

    def simulation(self, use: str = "simulate") -> SimulationSection:
        """The ``simulation:`` section with the defaults of ``use`` (:data:`SIMULATION_DEFAULTS`)."""
        return simulation_section(self.data, use, self)


def load(path: str | Path, kind: str) -> ConfigFile:
    """Read ``path`` (:func:`read_config`) and check it as a ``kind`` file (:func:`check_keys`)."""
    data, lines = read_config(path)
    check_keys(data, kind, path, lines)
    return ConfigFile(Path(path), kind, data, lines)


def load_checked(path: str | Path, kind: str) -> dict:
    """The checked mapping of :func:`load` (what the readers take)."""
    return load(path, kind).data


# ---------------------------------------------------------------------------- checking
@dataclass(frozen=True)
class _Source:
    """Where a checked mapping came from: the file and the line of each dotted key."""

    path: str
    lines: dict[str, int]

    def where(self, dotted: str) -> str:
        at = dotted
        while at:
            if at in self.lines:
                return f"{self.path}:{self.lines[at]}"
            cut = max(at.rfind("."), at.rfind("["))
            at = at[:cut] if cut > 0 else ""
        return self.path

    def fail(self, at: str, problem: str) -> None:
        where = self.where(at)
        raise ConfigError(": ".join(part for part in (where, at, problem) if part))


def _where(at: str) -> str:
    return at or "the top level"


def _check(value: Any, schema: Any, at: str, src: _Source) -> Any:
    """``value`` checked against ``schema`` (numeric text of a number leaf returned as a number)."""
    if schema is None:
        return value
    if isinstance(schema, Leaf):
        if schema.kind in ("number", "integer") and isinstance(value, str) and _numeric_text(value):
            value = float(value)
            value = int(value) if schema.kind == "integer" and value.is_integer() else value
        wrong = schema.problem(value)
        if wrong:
            src.fail(at, f"must be {wrong}, got {value!r}")
        return value
    if isinstance(schema, Either):
        if isinstance(value, dict):
            return _check(value, schema.mapping, at, src)
        wrong = schema.leaf.problem(value)
        if wrong:
            src.fail(at, f"must be {wrong} or a mapping of {', '.join(schema.mapping)}, got {value!r}")
        return value
    if isinstance(schema, list):
        if not isinstance(value, list):
            src.fail(at, f"must be a list, got {value!r}")
        for i, item in enumerate(value):
            value[i] = _check(item, schema[0], f"{at}[{i}]", src)
        return value
    if isinstance(schema, Typed):
        return _check_typed(value, schema, at, src)
    if not isinstance(value, dict):
        what = "must be a mapping" if at else "the config must be a mapping"
        src.fail(at, f"{what}, got {value!r}" + (" (leave the key out for its defaults)" if value is None else ""))
    if schema != ANY_KEYS:
        _check_mapping(value, schema, at, src)
    return value


def _check_mapping(value: dict, schema: dict, at: str, src: _Source, skip: tuple[str, ...] = ()) -> None:
    for key, sub in value.items():
        if (isinstance(key, str) and key.startswith("_")) or key in skip:
            continue
        dotted = f"{at}.{key}" if at else str(key)
        if key not in schema:
            hint = _suggestion(key, list(schema))
            src.fail(dotted, f"unknown key{hint}" if hint else f"unknown key; allowed in {_where(at)}: {', '.join(schema)}")
        value[key] = _check(sub, schema[key], dotted, src)


def _check_typed(value: Any, schema: Typed, at: str, src: _Source) -> Any:
    name = value if isinstance(value, str) else value.get("type", schema.default) if isinstance(value, dict) else None
    if name is None and not isinstance(value, dict):
        src.fail(at, f"must be a mapping with a type (one of {', '.join(schema.variants)}), got {value!r}")
    if name is None:
        src.fail(at, f"needs a type: one of {', '.join(schema.variants)}")
    where = f"{at}.type" if isinstance(value, dict) else at
    if not isinstance(name, str) or name not in schema.variants:
        src.fail(where, f"unknown type {name!r}{_suggestion(name, list(schema.variants))}; known: {', '.join(schema.variants)}")
    if isinstance(value, dict):
        _check_mapping(value, schema.variants[name], at, src, skip=("type",))
    return value


def _suggestion(key: Any, allowed: list[str]) -> str:
    close = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


# ---------------------------------------------------------------------------- typed sections and their defaults
#: the simulation dtypes a config may name (``simulation.dtype``, ``dataset.dtype``, benchmark cases)
DTYPES: dict[str, torch.dtype] = {"float64": torch.float64, "float32": torch.float32}


def torch_dtype(name: str, key: str = "dtype") -> torch.dtype:
    """The torch dtype a config names (:data:`DTYPES`); a ConfigError naming ``key`` otherwise."""
    if name not in DTYPES:
        raise ConfigError(f"{key} must be one of {sorted(DTYPES)}, got {name!r}")
    return DTYPES[name]


@dataclass(frozen=True)
class SimulationSection:
    """The ``simulation:`` section (docs/config.md): a horizon (``t_end_s`` s, or ``n_periods`` of
    the drive), the output count, solver and step (``dt_s`` s, or ``cfl`` = dt * omega_max),
    tolerances of the adaptive solvers, gradient and precision settings, and the overlap depth (mm)
    beyond which a run fails (None: only report it). Its defaults per use are
    :data:`SIMULATION_DEFAULTS`; :func:`simulation_section` reads one from a config."""

    t_end_s: float | None = None
    n_periods: float = 5
    n_out: int = SaveAt.n_out
    solver: str = Solver.name
    dt_s: float | None = Solver.dt
    cfl: float = Solver.cfl
    rtol: float = Solver.rtol
    atol: float = Solver.atol
    adjoint: bool = False
    dtype: str = "float64"
    device: str = "cpu"
    checkpoint: bool = False
    compile: bool = False
    backend: str = "auto"
    max_overlap_mm: float | None = Checks.max_overlap_mm

    @property
    def torch_dtype(self) -> torch.dtype:
        return torch_dtype(self.dtype, "simulation.dtype")

    def t_end(self, drive_period: Any) -> float:
        """The horizon (s): ``t_end_s``, else ``n_periods`` times the (longest) drive period."""
        if self.t_end_s is not None:
            return float(self.t_end_s)
        if drive_period is None:
            raise ConfigError("simulation: give t_end_s (the scene has no periodic drive to count n_periods)")
        return float(self.n_periods) * float(torch.as_tensor(drive_period, dtype=torch.float64).max())

    def gradient(self) -> Gradient:
        """The gradient mode of ``adjoint`` and ``checkpoint`` (:class:`~metarobo.options.Gradient`)."""
        return Gradient("adjoint" if self.adjoint else "checkpoint" if self.checkpoint else "discrete")

    def simulate_args(self, scene: Any) -> dict[str, Any]:
        """Keyword arguments of :func:`metarobo.simulate.simulate` for ``scene`` (a
        :class:`~metarobo.scene.Scene`: its drive period sets the horizon from ``n_periods``):
        ``t_end`` (s), the option objects ``saveat``, ``solver``, ``gradient`` and ``checks``
        (:mod:`metarobo.options`), ``dtype``, ``device``, ``compile`` and ``backend``. A value the
        option objects refuse is one ConfigError line."""
        try:
            saveat = SaveAt(n_out=int(self.n_out))
        except ValueError as exc:
            raise ConfigError(f"simulation: {exc}") from None
        return {"t_end": self.t_end(scene.drive_period), "saveat": saveat, **self.step_args(self.dt_s), "device": self.device, "backend": self.backend}

    def step_args(self, dt: float | None, **checks: Any) -> dict[str, Any]:
        """The stepping part of :meth:`simulate_args` at step ``dt`` (s; None: from ``cfl``): ``solver``,
        ``gradient``, ``checks`` (its fields overridden by ``checks``), ``dtype`` and ``compile``; what the
        optimisers pass to every evaluation, which set their own horizon and output times."""
        try:
            solver = Solver(self.solver, dt=dt, cfl=float(self.cfl), rtol=float(self.rtol), atol=float(self.atol))
            checked = dataclasses.replace(Checks(max_overlap_mm=self.max_overlap_mm), **checks)
        except ValueError as exc:
            raise ConfigError(f"simulation: {exc}") from None
        return {"solver": solver, "gradient": self.gradient(), "checks": checked, "dtype": self.torch_dtype, "compile": bool(self.compile)}

    def evaluation_args(self, dt: float | None, **checks: Any) -> dict[str, Any]:
        """:meth:`step_args` without the energy books: an optimiser's evaluation (faster; cost and
        gradient do not need them)."""
        return self.step_args(dt, **{"energy": False, **checks})


#: the ``simulation:`` defaults per use of a config. A plain simulation (``simulate``, benchmarks,
#: the training data's step) runs 5 drive periods; an optimisation scores the last of 10
#: (``optimize``, ``sweep``, ``robustness``, ``optimize-velocity``, multi-gait searches: at least
#: 2, the periodicity compares the last two); the walker's floor study (``walker-floor``) runs 20,
#: long enough for the gait on the floor to settle, with Verlet at cfl 1 in float32 (the floor
#: model's settings, also the walker env's :class:`~envs.full_model.FullWalkerBatch`)
SIMULATION_DEFAULTS: dict[str, SimulationSection] = {
    "simulate": SimulationSection(),
    "optimise": SimulationSection(n_periods=10),
    "walker_floor": SimulationSection(n_periods=20, cfl=1.0, dtype="float32"),
}


def simulation_section(cfg: dict, use: str = "simulate", source: ConfigFile | None = None) -> SimulationSection:
    """The ``simulation:`` section of ``cfg`` over the defaults of ``use`` (:data:`SIMULATION_DEFAULTS`),
    its keys checked (an unknown key or a wrong value: one ConfigError line, with file and line
    when ``source`` is given)."""
    if use not in SIMULATION_DEFAULTS:
        raise ValueError(f"unknown simulation use {use!r}; known: {sorted(SIMULATION_DEFAULTS)}")
    spec = cfg.get("simulation") or {}
    spec = dict(spec) if isinstance(spec, dict) else spec
    src = _Source(str(source.path), source.lines) if source is not None else _Source("", {})
    _check(spec, SCENE["simulation"], "simulation", src)
    return dataclasses.replace(SIMULATION_DEFAULTS[use], **spec)


@dataclass(frozen=True)
class RotatingSquaresSection:
    """The default start design (``design: {type: rotating_squares}``): rotation angle (deg),
    spacing a (mm) and hinge length l / a; the grid's defaults are :data:`GRID_DEFAULTS`."""

    angle_deg: float = 15.0
    spacing_mm: float = 15.0
    hinge_ratio: float = 0.15

    @classmethod
    def of(cls, spec: dict | None) -> RotatingSquaresSection:
        """The rotating-squares keys of a ``design:`` mapping over the defaults."""
        spec = spec or {}
        return cls(**{k: float(spec[k]) for k in ("angle_deg", "spacing_mm", "hinge_ratio") if k in spec})


DESIGN_DEFAULTS = RotatingSquaresSection()


def design_type(spec: dict | None) -> str:
    """The ``type`` of a ``design:`` mapping (:data:`DEFAULT_DESIGN_TYPE` when left out)."""
    return (spec or {}).get("type", DEFAULT_DESIGN_TYPE)
#: blocks along x and y when ``grid:`` leaves them out (the thesis's 13 x 7 path cases)
GRID_DEFAULTS = {"n_cols": 13, "n_rows": 7}


@dataclass(frozen=True)
class VelocitySection:
    """The ``velocity:`` section of a walker config: the drive cycles over which the forward body
    velocity is averaged (the last ``n_cycles``) and the sign of "forward" along x."""

    n_cycles: int = 4
    forward: float = 1.0

    @classmethod
    def of(cls, cfg: dict) -> VelocitySection:
        spec = cfg.get("velocity") or {}
        spec = dict(spec) if isinstance(spec, dict) else spec
        _check(spec, OPTIMISATION["velocity"], "velocity", _Source("", {}))
        return cls(int(spec.get("n_cycles", cls.n_cycles)), float(spec.get("forward", cls.forward)))


VELOCITY_DEFAULTS = VelocitySection()
