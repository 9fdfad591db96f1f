"""Surrogate experiments: a surrogate config (``scene_config``, ``dataset``, ``training``) resolved
into its scene, the dataset settings (how designs and drives are drawn) and the reference design
the surrogate's features are taken against. Read by the library's inference (the multi-gait
search screens candidates drawn like the training designs) and by ``training/`` (which generates
the data and trains)."""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from metarobo.config import DTYPES, RotatingSquaresSection, design_type, load_checked
from metarobo.errors import ConfigError
from metarobo.geometry import Design, rotating_squares
from metarobo.optimize import ConstraintSettings, _constraints_from_config
from metarobo.scene import Scene, scene_from_config

__all__ = ["DRIVES", "DTYPES", "FREQUENCY_SAMPLING", "NOT_SAMPLE_KEYS", "QUANTITIES",
           "DatasetConfig", "Experiment", "Family", "family_bases", "load_experiment",
           "portable_scene_cfg", "rotating_reference"]

#: how batch k's drive frequency is drawn: iid uniform, or the base-2 van der Corput point k + 1
#: (16, 14, 18, 13, 17, ... Hz for [12, 20]), which covers the range evenly with few batches
FREQUENCY_SAMPLING = ("uniform", "van_der_corput")
#: what drives a sample: ``sampled`` (each batch one frequency from ``frequency_hz``, each sample an
#: amplitude from ``amplitude_mm``) or ``conditions`` (every design at every condition (f, A) of the
#: scene config, e.g. the two fixed gaits of a multi-gait problem)
DRIVES = ("sampled", "conditions")
#: what a sample records: ``trajectory`` (the endeffector's last-period path, the path and
#: multi-gait problems) or ``walker_velocity`` (the walker on the floor of a velocity config such as
#: ``experiments/walker_velocity.yaml``: the mean forward velocity mm/s over its ``velocity.n_cycles``
#: last periods, the overlap penetration mm of ``optimizer.overlap_penalty`` and the foot path
#: relative to the body; the designs are offsets from the config's start design, any design type)
QUANTITIES = ("trajectory", "walker_velocity")


@dataclass(frozen=True)
class DatasetConfig:
    """How samples are drawn and simulated (the ``dataset:`` mapping of a surrogate config).

    n_samples: total samples (all shards); batch_size: samples per simulated batch (one drive
    frequency each); frequency_hz, amplitude_mm: uniform ranges (Hz, mm); angles_deg:
    rotating-squares angles (degrees) drawn uniformly; max_perturbation_mm: the perturbation scale
    of a sample is ``U(0, max)`` mm; smooth_modes: the smooth part is a sum of cosine modes up to
    this order over the grid; noise_fraction: share of the scale given to independent per-corner
    noise; history: optimisation histories (``history.jsonl`` of ``metarobo optimize`` or
    ``metarobo multigait``) whose visited designs are sampled with probability
    ``history_fraction`` (plus a perturbation of ``history_perturbation_mm``); n_periods: simulated
    periods from rest (the last is recorded); n_points: phase samples per period; dtype: the
    simulation's floating-point type (float32 is about 2.5x faster per step on CPU);
    frequency_sampling: one of :data:`FREQUENCY_SAMPLING` (each batch shares one frequency);
    hinge_ratios, spacings_mm: the rotating-squares hinge ratios and spacings (mm) drawn uniformly
    with the angles (None: the scene config's design); each sample's start family is the triple,
    and its constraints' hinge-length ratio is taken against that family's design; max_shift_mm:
    bound (mm) on every corner coordinate's offset from its family's design (the optimiser's
    ``max_shift_mm`` box; a draw beyond it is redrawn; None: no bound); drive: one of
    :data:`DRIVES` (with ``conditions``, ``n_samples`` and ``batch_size`` count (design, condition)
    pairs, each a multiple of the number of conditions, and ``frequency_hz`` / ``amplitude_mm``
    are the feature ranges, which must hold every condition); cfl: the step is ``cfl /
    omega_max``, the largest omega_max (rad/s) of every family's design (None: the scene config's
    ``simulation.cfl`` on its start design); quantity: one of :data:`QUANTITIES`.
    """

    n_samples: int = 2048
    batch_size: int = 32
    seed: int = 0
    frequency_hz: tuple[float, float] = (12.0, 20.0)
    amplitude_mm: tuple[float, float] = (1.5, 2.5)
    angles_deg: tuple[float, ...] = (13.0, 14.0, 15.0, 16.0, 17.0)
    max_perturbation_mm: float = 0.6
    smooth_modes: int = 3
    noise_fraction: float = 0.3
    history: tuple[str, ...] = ()
    history_fraction: float = 0.0
    history_perturbation_mm: float = 0.1
    n_periods: int = 8
    n_points: int = 24
    dtype: str = "float64"
    frequency_sampling: str = "uniform"
    hinge_ratios: tuple[float, ...] | None = None
    spacings_mm: tuple[float, ...] | None = None
    max_shift_mm: float | None = None
    drive: str = "sampled"
    cfl: float | None = None
    quantity: str = "trajectory"
    constraints: ConstraintSettings = field(default_factory=ConstraintSettings)

    def __post_init__(self) -> None:
        checks = [
            (self.n_samples >= 1, f"n_samples must be at least 1, got {self.n_samples}"),
            (self.batch_size >= 1, f"batch_size must be at least 1, got {self.batch_size}"),
            (0 < self.frequency_hz[0] <= self.frequency_hz[1], f"frequency_hz must be [low, high] with 0 < low <= high, got {self.frequency_hz}"),
            (0 < self.amplitude_mm[0] <= self.amplitude_mm[1], f"amplitude_mm must be [low, high] with 0 < low <= high, got {self.amplitude_mm}"),
            (len(self.angles_deg) >= 1, "angles_deg needs at least one angle"),
            (self.max_perturbation_mm >= 0, f"max_perturbation_mm must be >= 0, got {self.max_perturbation_mm}"),
            (self.smooth_modes >= 1, f"smooth_modes must be at least 1, got {self.smooth_modes}"),
            (0 <= self.noise_fraction <= 1, f"noise_fraction must be in [0, 1], got {self.noise_fraction}"),
            (0 <= self.history_fraction <= 1, f"history_fraction must be in [0, 1], got {self.history_fraction}"),
            (self.history_fraction == 0 or self.history, "history_fraction > 0 needs at least one history file"),
            (self.n_periods >= 2, f"n_periods must be at least 2 (periodicity compares the last two), got {self.n_periods}"),
            (self.n_points >= 3, f"n_points must be at least 3, got {self.n_points}"),
            (self.dtype in DTYPES, f"dtype must be one of {sorted(DTYPES)}, got {self.dtype!r}"),
            (self.frequency_sampling in FREQUENCY_SAMPLING, f"frequency_sampling must be one of {FREQUENCY_SAMPLING}, got {self.frequency_sampling!r}"),
            (self.hinge_ratios is None or (len(self.hinge_ratios) >= 1 and all(0 < r < 1 for r in self.hinge_ratios)),
             f"hinge_ratios must be a non-empty list of ratios in (0, 1), got {self.hinge_ratios}"),
            (self.spacings_mm is None or (len(self.spacings_mm) >= 1 and all(v > 0 for v in self.spacings_mm)),
             f"spacings_mm must be a non-empty list of positive spacings (mm), got {self.spacings_mm}"),
            (self.max_shift_mm is None or self.max_shift_mm > 0, f"max_shift_mm must be positive (mm) or null, got {self.max_shift_mm}"),
            (self.drive in DRIVES, f"drive must be one of {DRIVES}, got {self.drive!r}"),
            (self.cfl is None or 0 < self.cfl < 2, f"cfl must be in (0, 2) (verlet's stability limit) or null, got {self.cfl}"),
            (self.quantity in QUANTITIES, f"quantity must be one of {QUANTITIES}, got {self.quantity!r}"),
            (self.quantity == "trajectory" or self.drive == "sampled", "quantity 'walker_velocity' needs drive 'sampled'"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ConfigError(f"dataset: {msg}")

    @property
    def n_batches(self) -> int:
        return -(-self.n_samples // self.batch_size)

    def batch_samples(self, k: int) -> int:
        """Number of samples in batch ``k`` (the last may be short)."""
        return min(self.batch_size, self.n_samples - k * self.batch_size)

    @classmethod
    def from_dict(cls, spec: dict, base_dir: str | Path = ".") -> DatasetConfig:
        spec = dict(spec or {})
        known = set(cls.__dataclass_fields__)
        if set(spec) - known:
            raise ConfigError(f"dataset: unknown keys {sorted(set(spec) - known)}; known: {sorted(known)}")
        for key in ("frequency_hz", "amplitude_mm"):
            if key in spec:
                spec[key] = tuple(float(v) for v in spec[key])
                if len(spec[key]) != 2:
                    raise ConfigError(f"dataset.{key} must be a pair [low, high], got {spec[key]}")
        for key in ("angles_deg", "hinge_ratios", "spacings_mm"):
            if spec.get(key) is not None:
                spec[key] = tuple(float(v) for v in spec[key])
        if "history" in spec:
            spec["history"] = tuple(str((Path(base_dir) / p).resolve()) for p in spec["history"])
        spec["constraints"] = _constraints_from_config(spec.get("constraints", {}))
        try:
            return cls(**spec)
        except TypeError as exc:
            raise ConfigError(f"dataset: {exc}") from exc

    def to_dict(self) -> dict:
        out = asdict(self)
        for key in ("hinge_ratios", "spacings_mm", "max_shift_mm", "cfl"):  # absent when unset: old datasets keep their config hash
            if out[key] is None:
                del out[key]
        for key, default in (("drive", "sampled"), ("quantity", "trajectory")):  # likewise
            if out[key] == default:
                del out[key]
        return out

    def families(self, scene_cfg: dict) -> list[Family]:
        """Every start family (angle, hinge ratio, spacing) samples are drawn from: the angles times
        the hinge ratios times the spacings (the scene config's where unset)."""
        rs = RotatingSquaresSection.of(scene_cfg.get("design"))
        ratios = self.hinge_ratios or (rs.hinge_ratio,)
        spacings = self.spacings_mm or (rs.spacing_mm,)
        return [Family(a, r, s) for a in self.angles_deg for r in ratios for s in spacings]


@dataclass(frozen=True)
class Family:
    """A rotating-squares start family: angle (deg), hinge ratio (hinge length / spacing), spacing (mm)."""

    angle_deg: float
    hinge_ratio: float
    spacing_mm: float

    def design(self, like: Design) -> Design:
        """This family's design on ``like``'s grid."""
        return rotating_squares(like.n_cols, like.n_rows, self.angle_deg, self.spacing_mm, self.hinge_ratio)


@dataclass(frozen=True)
class Experiment:
    """A surrogate config resolved: the scene config (mapping), its scene, the dataset settings,
    the training settings (mapping) and the reference design the features are taken against."""

    scene_cfg: dict
    scene: Scene
    data: DatasetConfig
    training: dict
    reference: Design
    path: Path


#: scene-config keys that do not change what a sample means (search settings of metarobo multigait,
#: the surrogate config a velocity config's ``optimize-velocity`` uses)
NOT_SAMPLE_KEYS = ("_base_dir", "search", "surrogate")


def portable_scene_cfg(cfg: dict) -> dict:
    """A scene config without the keys that do not change what a sample means."""
    return {k: v for k, v in copy.deepcopy(cfg).items() if k not in NOT_SAMPLE_KEYS}


def load_experiment(path: str | Path) -> Experiment:
    """Read a surrogate config (``scene_config``, ``dataset``, ``training``; see
    ``experiments/surrogate_multigait.yaml``)."""
    path = Path(path)
    cfg = load_checked(path, "surrogate")
    if "scene_config" not in cfg:
        raise ConfigError(f"{path}: 'scene_config' (the experiment whose scene is learned) is missing")
    base = Path(cfg["_base_dir"])
    scene_cfg = load_checked(base / cfg["scene_config"], "experiment")
    scene = scene_from_config(scene_cfg)
    data = DatasetConfig.from_dict(cfg.get("dataset", {}), base)
    design_spec = scene_cfg.get("design", {})
    if data.quantity == "walker_velocity":  # the velocity search's box: offsets from the config's start design, whatever its type
        if scene.effect("floor") is None:
            raise ConfigError(f"{path}: dataset.quantity 'walker_velocity' needs a scene config with the walker on the floor (a 'floor' effect)")
        reference = scene.design.to(dtype=torch.float64)
    elif design_type(design_spec) != "rotating_squares":
        raise ConfigError(f"{path}: the surrogate needs a rotating_squares start design in the scene config (features are offsets from it)")
    else:
        reference = rotating_reference(scene.design, RotatingSquaresSection.of(design_spec).angle_deg, scene_cfg)
    if data.drive == "conditions":
        _check_conditions(data, scene_cfg, path)
    return Experiment(scene_cfg, scene, data, dict(cfg.get("training", {}) or {}), reference, path)


def _check_conditions(data: DatasetConfig, scene_cfg: dict, path: Path) -> None:
    """``drive: conditions``: the scene config has conditions, each inside the feature ranges, and
    the sample counts are multiples of their number."""
    conds = scene_cfg.get("conditions") or []
    if not conds:
        raise ConfigError(f"{path}: dataset.drive is 'conditions' but the scene config has no 'conditions' list")
    n = len(conds)
    for c in conds:
        f, a = float(c["frequency_hz"]), float(c["amplitude_mm"])
        if not (data.frequency_hz[0] <= f <= data.frequency_hz[1] and data.amplitude_mm[0] <= a <= data.amplitude_mm[1]):
            raise ConfigError(f"{path}: dataset.drive 'conditions': the condition at {f} Hz, {a} mm lies outside dataset.frequency_hz"
                              f" {list(data.frequency_hz)} / amplitude_mm {list(data.amplitude_mm)} (the feature ranges)")
    if data.batch_size % n or data.n_samples % n:
        raise ConfigError(f"{path}: dataset.drive 'conditions' simulates every design at the {n} conditions: batch_size ({data.batch_size})"
                          f" and n_samples ({data.n_samples}) must be multiples of {n}")


def family_bases(exp: Experiment) -> list[tuple[Family | None, Design]]:
    """Every start family of the experiment's dataset with its design (a ``walker_velocity``
    dataset: its one start design, family None)."""
    if exp.data.quantity == "walker_velocity":
        return [(None, exp.reference)]
    return [(fam, fam.design(exp.reference)) for fam in exp.data.families(exp.scene_cfg)]


def rotating_reference(like: Design, angle_deg: float, scene_cfg: dict) -> Design:
    """The rotating-squares design of ``like``'s grid at ``angle_deg`` with the scene config's spacing and hinge ratio."""
    rs = RotatingSquaresSection.of(scene_cfg.get("design"))
    return rotating_squares(like.n_cols, like.n_rows, angle_deg, rs.spacing_mm, rs.hinge_ratio)
