"""Scene: design + material + boundary conditions + actuation + endeffector + the list of effects.

A scene is an immutable description (tensors inside may carry gradients); state lives elsewhere.
Scenes load from plain YAML/TOML experiment configs (see ``experiments/``)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from metarobo.actuation import Clamp, PrescribedMotion, Strut
from metarobo.config import GRID_DEFAULTS, RotatingSquaresSection, design_type, read_config
from metarobo.effects import EFFECTS, Effect, Hinges
from metarobo.effects.hinges import STIFFNESS_SETS
from metarobo.errors import ConfigError
from metarobo.geometry import DEFAULT_AREAL_DENSITY, Design, rotating_squares
from metarobo.signals import make_signal

__all__ = ["Scene", "grid_block", "load_config", "scene_from_config"]


@dataclass(frozen=True)
class Scene:
    """Everything a simulation needs except the state.

    design: reference geometry (mm). areal_density: Mg/mm^2. effects: the physics to simulate, in
    evaluation order (nothing else runs). clamps, drives, struts: boundary conditions/actuators.
    endeffector: block id whose centroid traces the path. added_mass: block id -> extra mass (Mg).
    """

    design: Design
    effects: tuple[Effect, ...]
    clamps: tuple[Clamp, ...] = ()
    drives: tuple[PrescribedMotion, ...] = ()
    struts: tuple[Strut, ...] = ()
    endeffector: int | None = None
    areal_density: float = DEFAULT_AREAL_DENSITY
    added_mass: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "effects", tuple(self.effects))
        object.__setattr__(self, "clamps", tuple(self.clamps))
        object.__setattr__(self, "drives", tuple(self.drives))
        object.__setattr__(self, "struts", tuple(self.struts))
        d = self.design
        for c in self.clamps:
            d.check_block(c.block, "clamped block")
        for dr in self.drives:
            d.check_block(dr.block, "driven block")
        for st in self.struts:
            d.check_block(st.block_a, "strut block")
            d.check_block(st.block_b, "strut block")
        for blk in self.added_mass:
            d.check_block(blk, "added-mass block")
        if self.endeffector is not None:
            ee = d.check_block(self.endeffector, "endeffector block")
            if any(c.block == ee and set(c.dof_indices) >= {0, 1} for c in self.clamps):
                raise ConfigError(f"endeffector block {ee} is clamped: it cannot trace a path")
            if any(dr.block == ee for dr in self.drives):
                raise ConfigError(f"endeffector block {ee} is the driven block: choose another endeffector")
        if not self.areal_density > 0:
            raise ConfigError(f"areal_density must be positive (Mg/mm^2), got {self.areal_density}")
        names = [e.name for e in self.effects]
        if len(set(names)) != len(names):
            raise ConfigError(f"an effect is listed twice: {names}")

    def replace(self, **changes: Any) -> Scene:
        return dataclasses.replace(self, **changes)

    def effect(self, name: str) -> Effect | None:
        return next((e for e in self.effects if e.name == name), None)

    @property
    def drive_period(self):
        """Period (s) of the first drive or strut signal (tensor if batched), or None."""
        for a in (*self.drives, *self.struts):
            if a.signal.period is not None:
                return a.signal.period
        return None


# ---------------------------------------------------------------------------- configs
def load_config(path: str | Path) -> dict:
    """Read a YAML or TOML experiment config into a dict (:func:`metarobo.config.read_config`; no
    key check: :func:`metarobo.config.load` reads and checks)."""
    return read_config(path)[0]


def grid_block(spec: Any, n_cols: int, n_rows: int) -> int:
    """A block given as an id or as a name/position: ``[col, row]`` (negative counts from the end),
    or one of bottom_left, bottom_middle, bottom_right, top_left, top_middle, top_right,
    lower_right (= bottom_right), middle."""
    named = {
        "bottom_left": (0, 0),
        "bottom_middle": (n_cols // 2, 0),
        "bottom_right": (n_cols - 1, 0),
        "lower_left": (0, 0),
        "lower_middle": (n_cols // 2, 0),
        "lower_right": (n_cols - 1, 0),
        "top_left": (0, n_rows - 1),
        "top_middle": (n_cols // 2, n_rows - 1),
        "top_right": (n_cols - 1, n_rows - 1),
        "middle": (n_cols // 2, n_rows // 2),
    }
    if isinstance(spec, str):
        if spec not in named:
            raise ConfigError(f"unknown block name {spec!r}; use an id, [col, row] or one of {sorted(named)}")
        col, row = named[spec]
    elif isinstance(spec, (list, tuple)) and len(spec) == 2:
        col, row = (int(spec[0]) % n_cols if spec[0] < 0 else int(spec[0])), (int(spec[1]) % n_rows if spec[1] < 0 else int(spec[1]))
        if not (0 <= col < n_cols and 0 <= row < n_rows):
            raise ConfigError(f"block {spec} is outside the {n_cols} x {n_rows} grid")
    elif isinstance(spec, int):
        if not 0 <= spec < n_cols * n_rows:
            raise ConfigError(f"unknown block id {spec}: the {n_cols} x {n_rows} grid has ids 0..{n_cols * n_rows - 1}")
        return spec
    else:
        raise ConfigError(f"cannot read block {spec!r}")
    return row * n_cols + col


def _design_from_config(cfg: dict) -> Design:
    grid = cfg.get("grid", {})
    n_cols, n_rows = int(grid.get("n_cols", GRID_DEFAULTS["n_cols"])), int(grid.get("n_rows", GRID_DEFAULTS["n_rows"]))
    init = cfg.get("design") or {}
    kind = design_type(init)
    if kind == "rotating_squares":
        rs = RotatingSquaresSection.of(init)
        return rotating_squares(n_cols, n_rows, angle_deg=rs.angle_deg, spacing=rs.spacing_mm, hinge_ratio=rs.hinge_ratio)
    if kind == "file":
        if not init.get("path"):
            raise ConfigError("design: type file needs a path (a design .npy or .json, relative to the config)")
        p = Path(init["path"])
        if not p.is_absolute():
            p = Path(cfg.get("_base_dir", ".")) / p
        d = Design.load(p, n_cols=n_cols, n_rows=n_rows)
        if (d.n_cols, d.n_rows) != (n_cols, n_rows) and "grid" in cfg:
            raise ConfigError(f"design file {p} holds a {d.n_cols} x {d.n_rows} grid but the config says {n_cols} x {n_rows}")
        return d
    raise ConfigError(f"unknown design type {kind!r} (use rotating_squares or file)")


#: keys of a ``material.stiffness`` mapping and their units
STIFFNESS_KEYS = {"k_stretch": "N/mm", "k_shear": "N/mm", "k_rot": "N*mm/rad"}


def _stiffness(preset: Any) -> tuple[float, float, float]:
    """(k_stretch N/mm, k_shear N/mm, k_rot N*mm/rad) of ``material.stiffness``: the name of a
    set in ``STIFFNESS_SETS`` or a mapping of all three keys to positive finite numbers."""
    if isinstance(preset, str):
        if preset not in STIFFNESS_SETS:
            raise ConfigError(f"material.stiffness: unknown set {preset!r}; use {sorted(STIFFNESS_SETS)} or a mapping")
        return STIFFNESS_SETS[preset]
    keys = ", ".join(f"{k} ({unit})" for k, unit in STIFFNESS_KEYS.items())
    if not isinstance(preset, dict):
        raise ConfigError(f"material.stiffness must be one of {sorted(STIFFNESS_SETS)} or a mapping of {keys}, got {preset!r}")
    missing, unknown = [k for k in STIFFNESS_KEYS if k not in preset], sorted(set(preset) - set(STIFFNESS_KEYS))
    wrong = ([f"missing {', '.join(missing)}"] if missing else []) + ([f"unknown {', '.join(map(str, unknown))}"] if unknown else [])
    if wrong:
        raise ConfigError(f"material.stiffness: {'; '.join(wrong)}; the mapping needs {keys}")
    values = []
    for key, unit in STIFFNESS_KEYS.items():
        try:
            v = float(preset[key])
        except (TypeError, ValueError):
            raise ConfigError(f"material.stiffness.{key} must be a number ({unit}), got {preset[key]!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"material.stiffness.{key} must be a positive finite number ({unit}), got {v}")
        values.append(v)
    k_stretch, k_shear, k_rot = values
    return k_stretch, k_shear, k_rot


def _effects_from_config(cfg: dict) -> list[Effect]:
    ks, ksh, kr = _stiffness(cfg.get("material", {}).get("stiffness", "dynamic"))
    out: list[Effect] = []
    for spec in cfg.get("effects", ["hinges", "ground_damping"]):
        spec = {"type": spec} if isinstance(spec, str) else dict(spec)
        name = spec.pop("type")
        if name not in EFFECTS:
            raise ConfigError(f"unknown effect {name!r}; available: {sorted(EFFECTS)}")
        if name == "hinges":
            spec = {"k_stretch": ks, "k_shear": ksh, "k_rot": kr, **spec}
        try:
            out.append(EFFECTS[name](**spec))
        except TypeError as exc:
            raise ConfigError(f"effect {name!r}: {exc}") from exc
    if not any(isinstance(e, Hinges) for e in out):
        raise ConfigError("the scene lists no 'hinges' effect: the blocks would not be connected")
    return out


def scene_from_config(cfg: dict, design: Design | None = None) -> Scene:
    """Build a Scene from a config mapping (see experiments/*.yaml for the keys)."""
    design = design or _design_from_config(cfg)
    design.validate()
    nc, nr = design.n_cols, design.n_rows
    blk = lambda s: grid_block(s, nc, nr)
    try:
        clamps = [Clamp(blk(c["block"]), tuple(c.get("dofs", ("x", "y", "theta")))) if isinstance(c, dict) else Clamp(blk(c)) for c in cfg.get("clamps", [])]
        drives = []
        for d in cfg.get("drives", []):
            drives.append(
                PrescribedMotion(
                    blk(d["block"]), make_signal(d.get("signal", {})), float(d.get("direction_deg", 90.0)),
                    d.get("lateral", "fixed"), bool(d.get("rotation_fixed", False)),
                )
            )
        struts = [
            Strut(blk(s["block_a"]), blk(s["block_b"]), make_signal(s.get("signal", {})), bool(s.get("pinned_midpoint", False)),
                  float(s.get("actuator_mass", 0.0)))
            for s in cfg.get("struts", [])
        ]
    except (KeyError, ValueError) as exc:
        raise ConfigError(f"boundary conditions: {exc}") from exc
    ee = cfg.get("endeffector")
    material = cfg.get("material", {})
    return Scene(
        design=design,
        effects=tuple(_effects_from_config(cfg)),
        clamps=tuple(clamps),
        drives=tuple(drives),
        struts=tuple(struts),
        endeffector=None if ee is None else blk(ee),
        areal_density=float(material.get("areal_density", DEFAULT_AREAL_DENSITY)),
        added_mass={blk(k): float(v) for k, v in material.get("added_mass", {}).items()},
    )
