"""Every key a config file may hold, per file kind, and :func:`check_keys`, the strict check the
commands run on a config before they use it: an unknown key at any level (``optimiser:`` for
``optimizer:``, ``endefector:``) is one :class:`~metarobo.errors.ConfigError` line naming the file,
the key and the closest allowed one. Keys starting with ``_`` are the loader's (``_base_dir``).
What each key means, its units and default: ``docs/config.md``.

A schema is a plain tree:

* ``None``: any value (its reader checks it);
* a dict: a mapping with (a subset of) these keys, each value checked by its sub-schema;
* a one-item list ``[item]``: a list whose entries follow ``item``;
* :data:`ANY_KEYS`: a mapping with keys of its own (block ids, test names, keyword arguments);
* :class:`Either`: a plain value as it is, or a mapping checked by its schema;
* :class:`Typed`: a mapping whose ``type`` key (or a plain string naming the type) picks the keys.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from metarobo.errors import ConfigError

__all__ = ["ANY_KEYS", "KINDS", "Either", "Typed", "check_keys", "load_checked"]

#: a mapping whose keys are data, not names (checked by its reader)
ANY_KEYS = "any keys"


@dataclass(frozen=True)
class Either:
    """A plain value (any), or a mapping with the keys of ``mapping``."""

    mapping: dict


@dataclass(frozen=True)
class Typed:
    """A mapping whose ``type`` (``default`` when absent; None: required) selects its keys among
    ``variants`` (type name -> keys besides ``type``); a plain string is the type name alone."""

    default: str | None
    variants: dict


PERIODIC_SIGNAL = {"frequency_hz": None, "amplitude_mm": None}
SIGNAL = Typed("raised_cosine", {
    "raised_cosine": PERIODIC_SIGNAL,
    "sine": PERIODIC_SIGNAL,
    "triangle": PERIODIC_SIGNAL,
    "sampled": {"times_s": None, "positions_mm": None, "file": None},
})
STIFFNESS = {"k_stretch": None, "k_shear": None, "k_rot": None}
FLOOR = {"stiffness_n_mm": None, "delta_mm": None, "height_mm": None}
FRICTION = {"mu": None, "slip_velocity_mm_s": None, "damping_n_s_mm": None}
EFFECTS = Typed(None, {
    "hinges": STIFFNESS,
    "ground_damping": {"zeta": None, "spacing": None, "c_xy": None, "c_theta": None},
    "relative_damping": {"zeta": None, "spacing": None, "c_axial": None, "c_shear": None, "c_rot": None},
    "contact": {"k_contact": None, "min_angle_deg": None, "cutoff_angle_deg": None, "delta": None},
    "gravity": {"g_mm_s2": None, "direction_deg": None},
    "floor": FLOOR,
    "floor_friction": FRICTION,
})
CURVE = {"n_points": None, "direction": None, "ra_mm": None, "rb_mm": None, "phase0": None}
TARGET = Typed("figure8", {"figure8": CURVE, "ellipse": CURVE, "file": {"path": None, "n_points": None, "direction": None, "center": None}})

SCENE = {
    "grid": {"n_cols": None, "n_rows": None},
    "design": Typed("rotating_squares", {"rotating_squares": {"angle_deg": None, "spacing_mm": None, "hinge_ratio": None}, "file": {"path": None}}),
    "material": {"stiffness": Either(STIFFNESS), "areal_density": None, "added_mass": ANY_KEYS},
    "effects": [EFFECTS],
    "clamps": [Either({"block": None, "dofs": None})],
    "drives": [{"block": None, "signal": SIGNAL, "direction_deg": None, "lateral": None, "rotation_fixed": None}],
    "struts": [{"block_a": None, "block_b": None, "signal": SIGNAL, "pinned_midpoint": None, "actuator_mass": None}],
    "endeffector": None,
    "simulation": {key: None for key in (
        "t_end_s", "n_periods", "n_out", "solver", "dt_s", "cfl", "rtol", "atol", "adjoint", "dtype", "device", "checkpoint", "compile",
        "native", "max_overlap_mm")},
}
CONSTRAINTS = {key: None for key in (
    "min_corner_angle_deg", "min_gap_angle_deg", "min_separation_mm", "min_edge_mm", "hinge_length_ratio", "actuator", "max_speed_mm_s",
    "max_accel_mm_s2", "tol")}
OPTIMIZER = {
    **{key: None for key in (
        "maxeval", "ftol_rel", "xtol_rel", "parametrisation", "max_shift_mm", "length_scale_mm", "optimize_frequency", "optimize_amplitude",
        "cost", "frequency_scan", "scan_starts")},
    "bounds": {"frequency_hz": None, "amplitude_mm": None},
    "cost_options": ANY_KEYS,
    "constraints": CONSTRAINTS,
}
OPTIMISATION = {
    **SCENE,
    "target": TARGET,
    "conditions": [{"frequency_hz": None, "amplitude_mm": None, "target": TARGET, "weight": None}],
    "optimizer": OPTIMIZER,
    "search": ANY_KEYS,  # the global design search before MMA: checked by metarobo.search
    "velocity": {"n_cycles": None, "forward": None},
}
MULTIGAIT = {
    **OPTIMISATION,
    "search": {
        "simulator_only": {"maxeval": None},
        "surrogate_assisted": {key: None for key in (
            "checkpoint", "surrogate_config", "n_screen", "n_starts", "surrogate_maxeval", "trust_mm", "n_verify", "corrections",
            "correction_trust_mm", "refine_maxeval", "seed", "smooth_modes", "correction_modes")},
    },
}
DYNAMIC_PARAMETERS = {"k_stretch": None, "k_shear": None, "k_rot": None, "zeta": None}
CALIBRATION_DYNAMIC = {
    **SCENE,
    "markers": None,
    "data": {"tracks": None, "t0_s": None},
    "synthetic": {**{key: None for key in ("t_end_s", "fps", "mm_per_px", "marker_size_mm", "noise_dn", "seed", "cfl")}, "truth": DYNAMIC_PARAMETERS},
    "fit": {"parameters": None, "initial": DYNAMIC_PARAMETERS, "method": None, "cfl": None, "max_evals": None},
}
CALIBRATION_STATIC = {
    "specimen": {"n_cols": None, "n_rows": None, "angle_deg": None, "spacing_mm": None, "hinge_ratio": None},
    "tests": ANY_KEYS,
    "data": None,
    "fit": None,
    "initial": STIFFNESS,
    "truth": STIFFNESS,
}
SURROGATE = {
    "scene_config": None,
    "dataset": {**{key: None for key in (
        "n_samples", "batch_size", "seed", "frequency_hz", "amplitude_mm", "angles_deg", "max_perturbation_mm", "smooth_modes", "noise_fraction",
        "history", "history_fraction", "history_perturbation_mm", "n_periods", "n_points", "dtype", "frequency_sampling")}, "constraints": CONSTRAINTS},
    "training": {key: None for key in (
        "seed", "max_epochs", "batch_size", "lr", "weight_decay", "val_fraction", "test_fraction", "channels", "n_conv", "head_channels", "hidden")},
}
WALKER_ENV = {
    **{key: None for key in (
        "config", "cache_dir", "model", "control_period_s", "episode_time_s", "forward", "smoothness_penalty", "fall_penalty",
        "frequency_range_hz", "amplitude_min_mm", "amplitude_cap_mm", "moving_mass_g")},
    "floor": {**FLOOR, **FRICTION},
}
POLICY = {
    **{key: None for key in (
        "algorithm", "seed", "total_timesteps", "n_envs", "checkpoint_every_steps", "eval_every_steps", "n_eval_episodes", "baseline_grid")},
    "env": WALKER_ENV,
    "hyperparameters": ANY_KEYS,  # SB3 keyword arguments (optionally per algorithm: ppo, sac)
    "policy_kwargs": ANY_KEYS,
}
SCHEDULE = {
    "moving_mass_g": None,
    "segments": [{"frequency_hz": None, "amplitude_mm": None, "duration_s": None, "waveform": None}],
    "signal": {"t_s": None, "position_mm": None, "csv": None},
    "design": None,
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
    at any level; also where a section that must be a mapping or a list is something else."""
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


def _check(value: Any, schema: Any, at: str, path: str) -> None:
    if schema is None:
        return
    if isinstance(schema, Either):
        if isinstance(value, dict):
            _check(value, schema.mapping, at, path)
        return
    if isinstance(schema, list):
        if not isinstance(value, list):
            _fail(path, f"{at} must be a list, got {type(value).__name__} {value!r}")
        for i, item in enumerate(value):
            _check(item, schema[0], f"{at}[{i}]", path)
        return
    if isinstance(schema, Typed):
        _check_typed(value, schema, at, path)
        return
    if not isinstance(value, dict):
        what = f"{at} must be a mapping" if at else "the config must be a mapping"
        _fail(path, f"{what}, got {type(value).__name__} {value!r}" + (" (leave the key out for its defaults)" if value is None else ""))
    if schema == ANY_KEYS:
        return
    for key, sub in value.items():
        if isinstance(key, str) and key.startswith("_"):
            continue
        dotted = f"{at}.{key}" if at else str(key)
        if key not in schema:
            _unknown(key, dotted, list(schema), at, path)
        _check(sub, schema[key], dotted, path)


def _check_typed(value: Any, schema: Typed, at: str, path: str) -> None:
    name = value if isinstance(value, str) else value.get("type", schema.default) if isinstance(value, dict) else None
    if name is None and not isinstance(value, dict):
        _fail(path, f"{at} must be a mapping with a type (one of {', '.join(schema.variants)}), got {type(value).__name__} {value!r}")
    if name is None:
        _fail(path, f"{at} needs a type: one of {', '.join(schema.variants)}")
    where = f"{at}.type" if isinstance(value, dict) else at
    if not isinstance(name, str) or name not in schema.variants:
        hint = _suggestion(name, list(schema.variants))
        _fail(path, f"{where}: unknown type {name!r}{hint}; known: {', '.join(schema.variants)}")
    if isinstance(value, dict):
        _check({k: v for k, v in value.items() if k != "type"}, schema.variants[name], at, path)


def _suggestion(key: Any, allowed: list[str]) -> str:
    close = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _unknown(key: Any, dotted: str, allowed: list[str], at: str, path: str) -> None:
    _fail(path, f"unknown key {dotted!r}{_suggestion(key, allowed)}; allowed in {_where(at)}: {', '.join(allowed)}")
