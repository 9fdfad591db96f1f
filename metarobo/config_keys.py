"""Every key a config file may hold, per file kind, and :func:`check_keys`, the strict check the
commands run on a config before they use it: an unknown key at any level (``optimiser:`` for
``optimizer:``, ``endefector:``) is one :class:`~metarobo.errors.ConfigError` line naming the file,
the key and the closest allowed one; so is a value of the wrong kind (text or NaN where a number
belongs, a negative step, a fractional count). Keys starting with ``_`` are the loader's
(``_base_dir``). What each key means, its units and default: ``docs/config.md``.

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

from metarobo.errors import ConfigError

__all__ = ["ANY_KEYS", "KINDS", "Either", "Leaf", "Typed", "check_keys", "load_checked"]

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
    "gravity": {"g_mm_s2": PARAM, "direction_deg": NUM},
    "floor": FLOOR,
    "floor_friction": FRICTION,
})
CURVE = {"n_points": Leaf("integer", low=3, high=10**6), "direction": _choice("ccw", "cw"), "ra_mm": NUM, "rb_mm": NUM, "phase0": NUM}
TARGET = Typed("figure8", {"figure8": CURVE, "ellipse": CURVE,
                           "file": {"path": TEXT, "n_points": CURVE["n_points"], "direction": CURVE["direction"], "center": FLAG}})
DTYPE = _choice("float64", "float32")

SCENE = {
    "grid": {"n_cols": GRID_AXIS, "n_rows": GRID_AXIS},
    "design": Typed("rotating_squares", {"rotating_squares": {"angle_deg": NUM, "spacing_mm": POS, "hinge_ratio": NUM}, "file": {"path": TEXT}}),
    "material": {"stiffness": Either(TEXT, STIFFNESS), "areal_density": POS, "added_mass": ANY_KEYS},
    "effects": [EFFECTS],
    "clamps": [Either(BLOCK, {"block": BLOCK, "dofs": [Leaf("choice", choices=(0, 1, 2, "x", "y", "theta"))]})],
    "drives": [{"block": BLOCK, "signal": SIGNAL, "direction_deg": NUM, "lateral": _choice("fixed", "free"), "rotation_fixed": FLAG}],
    "struts": [{"block_a": BLOCK, "block_b": BLOCK, "signal": SIGNAL, "pinned_midpoint": FLAG, "actuator_mass": NONNEG}],
    "endeffector": _opt(BLOCK),
    "simulation": {
        "t_end_s": POS, "n_periods": POS, "n_out": N_OUT, "solver": TEXT, "dt_s": _opt(POS), "cfl": POS, "rtol": POS, "atol": POS,
        "adjoint": FLAG, "dtype": DTYPE, "device": TEXT, "checkpoint": FLAG, "compile": FLAG, "backend": _choice("auto", "native", "torch"), "max_overlap_mm": _opt(NONNEG)},
}
CONSTRAINTS = {
    "min_corner_angle_deg": _opt(NUM), "min_gap_angle_deg": _opt(NUM), "min_separation_mm": _opt(NUM), "min_edge_mm": _opt(NUM),
    "hinge_length_ratio": _opt(PAIR), "actuator": FLAG, "max_speed_mm_s": POS, "max_accel_mm_s2": POS, "tol": NONNEG}
OPTIMIZER = {
    "maxeval": COUNT, "ftol_rel": NONNEG, "xtol_rel": NONNEG, "parametrisation": _choice("free_corners", "bond_shifts"),
    "max_shift_mm": POS, "length_scale_mm": _opt(POS), "optimize_frequency": FLAG, "optimize_amplitude": FLAG,
    "cost": _choice("l2", "phase_free", "fourier"), "frequency_scan": INDEX, "scan_starts": COUNT,
    "bounds": {"frequency_hz": _opt(PAIR), "amplitude_mm": _opt(PAIR)},
    "cost_options": ANY_KEYS,
    "constraints": CONSTRAINTS,
}
OPTIMISATION = {
    **SCENE,
    "target": TARGET,
    "conditions": [{"frequency_hz": POS, "amplitude_mm": NUM, "target": TARGET, "weight": NONNEG}],
    "optimizer": OPTIMIZER,
    "search": ANY_KEYS,  # the global design search before MMA: checked by metarobo.search
    "velocity": {"n_cycles": COUNT, "forward": NUM},
}
MULTIGAIT = {
    **OPTIMISATION,
    "search": {
        "simulator_only": {"maxeval": COUNT},
        "surrogate_assisted": {
            "checkpoint": TEXT, "surrogate_config": TEXT, "n_screen": COUNT, "n_starts": COUNT, "surrogate_maxeval": COUNT, "trust_mm": POS,
            "n_verify": COUNT, "corrections": INDEX, "correction_trust_mm": NUMBERS, "refine_maxeval": INDEX, "seed": INDEX,
            "smooth_modes": COUNT, "correction_modes": _opt(INDEX)},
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
        "frequency_sampling": _choice("uniform", "van_der_corput"), "constraints": CONSTRAINTS},
    "training": {
        "seed": INDEX, "max_epochs": COUNT, "batch_size": COUNT, "lr": POS, "weight_decay": NONNEG, "val_fraction": FRACTION,
        "test_fraction": FRACTION, "channels": COUNT, "n_conv": COUNT, "head_channels": COUNT, "hidden": COUNT},
}
WALKER_ENV = {
    "config": TEXT, "cache_dir": TEXT, "model": _choice("full", "map"), "control_period_s": POS, "episode_time_s": POS, "forward": NUM,
    "smoothness_penalty": NONNEG, "fall_penalty": NONNEG, "frequency_range_hz": PAIR, "amplitude_min_mm": NONNEG, "amplitude_cap_mm": POS,
    "moving_mass_g": POS,
    "floor": {**FLOOR, **FRICTION},
}
POLICY = {
    "algorithm": _choice("ppo", "sac"), "seed": INDEX, "total_timesteps": COUNT, "n_envs": COUNT, "checkpoint_every_steps": COUNT,
    "eval_every_steps": COUNT, "n_eval_episodes": COUNT, "baseline_grid": Leaf("integer", low=2),
    "env": WALKER_ENV,
    "hyperparameters": ANY_KEYS,  # SB3 keyword arguments (optionally per algorithm: ppo, sac)
    "policy_kwargs": ANY_KEYS,
}
SCHEDULE = {
    "moving_mass_g": POS,
    "segments": [{"frequency_hz": POS, "amplitude_mm": NONNEG, "duration_s": POS, "waveform": _choice("triangle", "sine")}],
    "signal": {"t_s": NUMBERS, "position_mm": NUMBERS, "csv": TEXT},
    "design": _opt(TEXT),
}


def _union(*schemas: dict) -> dict:
    """Keys allowed by any of ``schemas`` (a key's sub-schema from the last that has it, unless
    one of them takes any keys there)."""
    out: dict = {}
    for schema in schemas:
        for key, sub in schema.items():
            out[key] = ANY_KEYS if ANY_KEYS in (out.get(key), sub) else sub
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
    "schedule": SCHEDULE,
}


def check_keys(cfg: Any, kind: str, path: str | Path) -> None:
    """Raise :class:`ConfigError` (one line naming ``path``, the dotted key and the closest allowed
    key) at the first key of ``cfg`` that the schema of ``kind`` (:data:`KINDS`) does not allow,
    at any level, at a value of the wrong kind, and where a section that must be a mapping or a
    list is something else. Numbers that YAML 1.1 reads as text (``1e3``, ``1.0e31``: it wants
    ``1.0e+31``) are turned into numbers in place, as their readers would."""
    if kind not in KINDS:
        raise ValueError(f"unknown config kind {kind!r}; known: {sorted(KINDS)}")
    _check(cfg, KINDS[kind], "", f"{path}")


def load_checked(path: str | Path, kind: str) -> dict:
    """:func:`~metarobo.scene.load_config` of ``path`` with its keys checked (:func:`check_keys`)."""
    from metarobo.scene import load_config

    cfg = load_config(path)
    check_keys(cfg, kind, path)
    return cfg


def _where(at: str) -> str:
    return at or "the top level"


def _fail(path: str, message: str) -> None:
    raise ConfigError(f"{path}: {message}")


def _check(value: Any, schema: Any, at: str, path: str) -> Any:
    """``value`` checked against ``schema`` (numeric text of a number leaf returned as a number)."""
    if schema is None:
        return value
    if isinstance(schema, Leaf):
        if schema.kind in ("number", "integer") and isinstance(value, str) and _numeric_text(value):
            value = float(value)
            value = int(value) if schema.kind == "integer" and value.is_integer() else value
        wrong = schema.problem(value)
        if wrong:
            _fail(path, f"{at} must be {wrong}, got {value!r}")
        return value
    if isinstance(schema, Either):
        if isinstance(value, dict):
            return _check(value, schema.mapping, at, path)
        wrong = schema.leaf.problem(value)
        if wrong:
            _fail(path, f"{at} must be {wrong} or a mapping of {', '.join(schema.mapping)}, got {value!r}")
        return value
    if isinstance(schema, list):
        if not isinstance(value, list):
            _fail(path, f"{at} must be a list, got {value!r}")
        for i, item in enumerate(value):
            value[i] = _check(item, schema[0], f"{at}[{i}]", path)
        return value
    if isinstance(schema, Typed):
        return _check_typed(value, schema, at, path)
    if not isinstance(value, dict):
        what = f"{at} must be a mapping" if at else "the config must be a mapping"
        _fail(path, f"{what}, got {value!r}" + (" (leave the key out for its defaults)" if value is None else ""))
    if schema != ANY_KEYS:
        _check_mapping(value, schema, at, path)
    return value


def _check_mapping(value: dict, schema: dict, at: str, path: str, skip: tuple[str, ...] = ()) -> None:
    for key, sub in value.items():
        if (isinstance(key, str) and key.startswith("_")) or key in skip:
            continue
        dotted = f"{at}.{key}" if at else str(key)
        if key not in schema:
            _unknown(key, dotted, list(schema), at, path)
        value[key] = _check(sub, schema[key], dotted, path)


def _check_typed(value: Any, schema: Typed, at: str, path: str) -> Any:
    name = value if isinstance(value, str) else value.get("type", schema.default) if isinstance(value, dict) else None
    if name is None and not isinstance(value, dict):
        _fail(path, f"{at} must be a mapping with a type (one of {', '.join(schema.variants)}), got {value!r}")
    if name is None:
        _fail(path, f"{at} needs a type: one of {', '.join(schema.variants)}")
    where = f"{at}.type" if isinstance(value, dict) else at
    if not isinstance(name, str) or name not in schema.variants:
        hint = _suggestion(name, list(schema.variants))
        _fail(path, f"{where}: unknown type {name!r}{hint}; known: {', '.join(schema.variants)}")
    if isinstance(value, dict):
        _check_mapping(value, schema.variants[name], at, path, skip=("type",))
    return value


def _suggestion(key: Any, allowed: list[str]) -> str:
    close = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _unknown(key: Any, dotted: str, allowed: list[str], at: str, path: str) -> None:
    _fail(path, f"unknown key {dotted!r}{_suggestion(key, allowed)}; allowed in {_where(at)}: {', '.join(allowed)}")
