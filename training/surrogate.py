"""Learned surrogate of the endeffector's limit-cycle trajectory: (design, f, A) -> (n, 2) mm.

Features (layout version :data:`LAYOUT_VERSION`): the design as a 2-D grid of blocks
``(n_rows, n_cols)`` with 8 channels, the corner offsets (mm) of each block from the reference
rotating-squares design (corners 0..3, x then y), standardised per channel; the drive frequency (Hz)
and amplitude (mm) mapped linearly from the dataset ranges to ``[-1, 1]``, fed both as constant
grid channels and to the head. Target: the last-period trajectory divided by the amplitude (the
response is nearly linear in A), standardised per output. The model (:class:`GridCNN`) is a small
residual CNN over the grid followed by an MLP on the flattened grid (block positions matter: the
clamps, drive and endeffector sit at fixed places), so it is differentiable in corners, f and A.

Training is a Lightning module (:class:`SurrogateModule`) and datamodule (:class:`SurrogateData`);
:func:`train` runs it with deterministic seeds, CSV and TensorBoard logs and checkpoints (last +
best), resumes from ``last.ckpt``, and takes any Lightning accelerator/strategy (``ddp``) and
device/node count without code changes. :func:`load_surrogate` refuses, with a
:class:`SurrogateError` naming the difference, a checkpoint made for another grid, number of
points or feature layout.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytorch_lightning as pl
import torch
from torch import nn

from metarobo.errors import ConfigError
from training.dataset import Experiment, load_datasets

__all__ = [
    "LAYOUT_VERSION",
    "FeatureLayout",
    "GridCNN",
    "SurrogateData",
    "SurrogateError",
    "SurrogateModule",
    "TrainSettings",
    "expected_layout",
    "export_weights",
    "load_surrogate",
    "split_indices",
    "train",
    "trajectory_rmse_mm",
]

#: version of the feature/target layout; a checkpoint of another version is refused
LAYOUT_VERSION = 1
CHANNELS = tuple(f"d{xy}{c}" for c in range(4) for xy in "xy")
GLOBALS = ("frequency_hz", "amplitude_mm")


class SurrogateError(ConfigError):
    """A checkpoint that does not fit the scene or feature layout it is used with."""


@dataclass(frozen=True)
class FeatureLayout:
    """What a checkpoint's inputs and outputs mean: grid, phase samples, channel and global names,
    the input ranges (Hz, mm) and the layout version."""

    n_cols: int
    n_rows: int
    n_points: int
    frequency_hz: tuple[float, float]
    amplitude_mm: tuple[float, float]
    channels: tuple[str, ...] = CHANNELS
    globals_: tuple[str, ...] = GLOBALS
    version: int = LAYOUT_VERSION

    def to_dict(self) -> dict:
        return {"n_cols": self.n_cols, "n_rows": self.n_rows, "n_points": self.n_points, "frequency_hz": list(self.frequency_hz),
                "amplitude_mm": list(self.amplitude_mm), "channels": list(self.channels), "globals": list(self.globals_), "version": self.version}

    @classmethod
    def from_dict(cls, d: dict) -> FeatureLayout:
        return cls(int(d["n_cols"]), int(d["n_rows"]), int(d["n_points"]), tuple(d["frequency_hz"]), tuple(d["amplitude_mm"]),
                   tuple(d["channels"]), tuple(d["globals"]), int(d["version"]))

    def check(self, expected: FeatureLayout, source: str) -> None:
        """Raise :class:`SurrogateError` naming every difference to ``expected``."""
        diffs = []
        if (self.n_cols, self.n_rows) != (expected.n_cols, expected.n_rows):
            diffs.append(f"it was trained for a {self.n_cols} x {self.n_rows} grid, the scene is {expected.n_cols} x {expected.n_rows}")
        if self.n_points != expected.n_points:
            diffs.append(f"it predicts {self.n_points} phase samples, the scene's targets have {expected.n_points}")
        if self.version != expected.version or self.channels != expected.channels or self.globals_ != expected.globals_:
            diffs.append(f"its feature layout (version {self.version}, channels {list(self.channels)}, globals {list(self.globals_)}) is not"
                         f" this code's (version {expected.version}, channels {list(expected.channels)}, globals {list(expected.globals_)})")
        if diffs:
            raise SurrogateError(f"checkpoint {source} does not fit: " + "; ".join(diffs))


class GridCNN(nn.Module):
    """Residual CNN over the block grid + MLP head.

    Input: grid features ``(B, 8, n_rows, n_cols)`` (standardised offsets) and globals ``(B, 2)``
    (in ``[-1, 1]``); output ``(B, 2 n_points)`` standardised trajectory/amplitude.
    """

    def __init__(self, n_cols: int, n_rows: int, n_points: int, channels: int = 48, n_conv: int = 4, head_channels: int = 16, hidden: int = 256) -> None:
        super().__init__()
        n_in = len(CHANNELS) + len(GLOBALS)
        self.stem = nn.Sequential(nn.Conv2d(n_in, channels, 3, padding=1), nn.GELU())
        self.blocks = nn.ModuleList(nn.Sequential(nn.Conv2d(channels, channels, 3, padding=1), nn.GELU()) for _ in range(n_conv - 1))
        self.reduce = nn.Sequential(nn.Conv2d(channels, head_channels, 1), nn.GELU())
        self.head = nn.Sequential(
            nn.Linear(head_channels * n_cols * n_rows + len(GLOBALS), hidden), nn.GELU(),
            nn.Linear(hidden, hidden), nn.GELU(),
            nn.Linear(hidden, 2 * n_points),
        )

    def forward(self, grid: torch.Tensor, glob: torch.Tensor) -> torch.Tensor:
        g = glob[:, :, None, None].expand(-1, -1, *grid.shape[-2:])
        h = self.stem(torch.cat([grid, g], 1))
        for block in self.blocks:
            h = h + block(h)
        h = self.reduce(h).flatten(1)
        return self.head(torch.cat([h, glob], 1))


def trajectory_rmse_mm(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """RMS Euclidean point error (mm) over all samples and phase points of ``(B, n, 2)`` paths."""
    return (pred - true).pow(2).sum(-1).mean().sqrt()


class SurrogateModule(pl.LightningModule):
    """The surrogate with its normalisation (buffers) and layout; :meth:`predict_mm` maps designs
    ``(B, n_blocks, 4, 2)`` mm, f ``(B,)`` Hz and A ``(B,)`` mm to trajectories ``(B, n, 2)`` mm,
    differentiably."""

    def __init__(self, layout: dict, reference_corners: list, model: dict | None = None, lr: float = 2e-3, weight_decay: float = 1e-5,
                 max_epochs: int = 100, split: dict | None = None, provenance: dict | None = None) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.layout = FeatureLayout.from_dict(layout)
        L = self.layout
        self.net = GridCNN(L.n_cols, L.n_rows, L.n_points, **(model or {}))
        self.register_buffer("reference", torch.as_tensor(np.asarray(reference_corners), dtype=torch.float32))
        self.register_buffer("x_mean", torch.zeros(len(CHANNELS)))
        self.register_buffer("x_std", torch.ones(len(CHANNELS)))
        self.register_buffer("y_mean", torch.zeros(2 * L.n_points))
        self.register_buffer("y_std", torch.ones(2 * L.n_points))

    # --- features
    def grid_features(self, corners: torch.Tensor) -> torch.Tensor:
        """Standardised corner offsets ``(B, 8, n_rows, n_cols)`` of designs ``(B, n_blocks, 4, 2)`` mm."""
        L = self.layout
        off = (corners.to(self.reference) - self.reference).reshape(corners.shape[0], L.n_rows, L.n_cols, 8)
        return ((off - self.x_mean) / self.x_std).permute(0, 3, 1, 2)

    def global_features(self, frequency_hz: torch.Tensor, amplitude_mm: torch.Tensor) -> torch.Tensor:
        (f0, f1), (a0, a1) = self.layout.frequency_hz, self.layout.amplitude_mm
        f = 2 * (frequency_hz.to(self.reference) - f0) / max(f1 - f0, 1e-9) - 1
        a = 2 * (amplitude_mm.to(self.reference) - a0) / max(a1 - a0, 1e-9) - 1
        return torch.stack([f, a], -1)

    def set_normalisation(self, corners: torch.Tensor, trajectory: torch.Tensor, amplitude_mm: torch.Tensor) -> None:
        """Per-channel input and per-output target statistics from training data (mm)."""
        off = (corners.to(self.reference) - self.reference).reshape(corners.shape[0], -1, 8)
        self.x_mean.copy_(off.mean((0, 1)))
        self.x_std.copy_(off.std((0, 1)).clamp_min(1e-6))
        y = (trajectory.to(self.reference) / amplitude_mm.to(self.reference)[:, None, None]).reshape(len(trajectory), -1)
        self.y_mean.copy_(y.mean(0))
        self.y_std.copy_(y.std(0).clamp_min(1e-6))

    def forward(self, corners: torch.Tensor, frequency_hz: torch.Tensor, amplitude_mm: torch.Tensor) -> torch.Tensor:
        """Standardised outputs ``(B, 2 n)``."""
        return self.net(self.grid_features(corners), self.global_features(frequency_hz, amplitude_mm))

    def predict_mm(self, corners: torch.Tensor, frequency_hz: torch.Tensor, amplitude_mm: torch.Tensor) -> torch.Tensor:
        """Trajectories ``(B, n, 2)`` mm (differentiable in all inputs)."""
        y = self(corners, frequency_hz, amplitude_mm) * self.y_std + self.y_mean
        return y.reshape(len(y), self.layout.n_points, 2) * amplitude_mm.to(y)[:, None, None]

    # --- training
    def _step(self, batch, stage: str) -> torch.Tensor:
        corners, f, a, traj = batch
        y = (traj / a[:, None, None]).reshape(len(traj), -1)
        out = self(corners, f, a)
        loss = nn.functional.mse_loss(out, (y - self.y_mean) / self.y_std)
        pred = (out * self.y_std + self.y_mean).reshape_as(traj) * a[:, None, None]
        self.log(f"{stage}_loss", loss, prog_bar=stage != "train", on_epoch=True, on_step=False, sync_dist=True, batch_size=len(traj))
        self.log(f"{stage}_rmse_mm", trajectory_rmse_mm(pred, traj), prog_bar=stage == "val", on_epoch=True, on_step=False, sync_dist=True, batch_size=len(traj))
        return loss

    def training_step(self, batch, batch_idx):
        return self._step(batch, "train")

    def validation_step(self, batch, batch_idx):
        self._step(batch, "val")

    def test_step(self, batch, batch_idx):
        self._step(batch, "test")

    def configure_optimizers(self):
        opt = torch.optim.AdamW(self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(int(self.hparams.max_epochs), 1))
        return {"optimizer": opt, "lr_scheduler": sched}


def split_indices(sample_index: np.ndarray, seed: int, val_fraction: float, test_fraction: float, part: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Deterministic train/val/test split (positions into the arrays) keyed on each sample's index
    in its dataset folder (``part``), so a dataset that grows (resumed generation) keeps every
    sample in its split."""
    part = np.zeros(len(sample_index), dtype=int) if part is None else np.asarray(part)
    u = np.empty(len(sample_index))
    for p in np.unique(part):
        sel = part == p
        u[sel] = np.random.default_rng([seed, 7, int(p)]).random(int(sample_index[sel].max()) + 1)[sample_index[sel]]
    return {"test": np.flatnonzero(u < test_fraction), "val": np.flatnonzero((u >= test_fraction) & (u < test_fraction + val_fraction)),
            "train": np.flatnonzero(u >= test_fraction + val_fraction)}


class SurrogateData(pl.LightningDataModule):
    """Valid samples of one or more dataset folders of a scene as tensors (corners, f, A,
    trajectory), split by :func:`split_indices`."""

    def __init__(self, roots: list[str | Path], batch_size: int = 64, seed: int = 0, val_fraction: float = 0.1, test_fraction: float = 0.1) -> None:
        super().__init__()
        self.roots, self.batch_size, self.seed = [str(r) for r in roots], int(batch_size), int(seed)
        self.val_fraction, self.test_fraction = float(val_fraction), float(test_fraction)
        self.manifest: dict = {}
        self.arrays: dict[str, np.ndarray] = {}
        self.splits: dict[str, np.ndarray] = {}

    def setup(self, stage: str | None = None) -> None:
        if self.arrays:
            return
        manifests, arrays = load_datasets(self.roots)
        self.manifest = manifests[0]
        self.config_hashes = [m["config_hash"] for m in manifests]
        keep = arrays["valid"].astype(bool)
        self.arrays = {k: v[keep] for k, v in arrays.items()}
        if not len(self.arrays["valid"]):
            raise ConfigError(f"{self.roots} hold no valid samples")
        self.splits = split_indices(self.arrays["sample_index"], self.seed, self.val_fraction, self.test_fraction, self.arrays["part"])
        empty = [name for name, idx in self.splits.items() if not len(idx)]
        if empty:
            raise ConfigError(f"{self.roots}: the {', '.join(empty)} split(s) are empty with {len(self.arrays['valid'])} valid samples;"
                              " generate more samples or change training.val_fraction/test_fraction")

    def tensors(self, split: str) -> tuple[torch.Tensor, ...]:
        idx = self.splits[split]
        a = self.arrays
        return (torch.as_tensor(a["corners"][idx], dtype=torch.float32), torch.as_tensor(a["frequency_hz"][idx], dtype=torch.float32),
                torch.as_tensor(a["amplitude_mm"][idx], dtype=torch.float32), torch.as_tensor(a["trajectory"][idx], dtype=torch.float32))

    def _loader(self, split: str, shuffle: bool) -> torch.utils.data.DataLoader:
        ds = torch.utils.data.TensorDataset(*self.tensors(split))
        gen = torch.Generator().manual_seed(self.seed)
        return torch.utils.data.DataLoader(ds, batch_size=self.batch_size, shuffle=shuffle, generator=gen if shuffle else None)

    def train_dataloader(self):
        return self._loader("train", True)

    def val_dataloader(self):
        return self._loader("val", False)

    def test_dataloader(self):
        return self._loader("test", False)


@dataclass(frozen=True)
class TrainSettings:
    """The ``training:`` mapping: seed, epochs, batch size, AdamW learning rate and weight decay,
    split fractions, and the CNN sizes (channels, n_conv, head_channels, hidden)."""

    seed: int = 0
    max_epochs: int = 100
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-5
    val_fraction: float = 0.1
    test_fraction: float = 0.1
    channels: int = 48
    n_conv: int = 4
    head_channels: int = 16
    hidden: int = 256

    @classmethod
    def from_dict(cls, spec: dict, **overrides) -> TrainSettings:
        spec = {**dict(spec or {}), **{k: v for k, v in overrides.items() if v is not None}}
        unknown = set(spec) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"training: unknown keys {sorted(unknown)}; known: {sorted(cls.__dataclass_fields__)}")
        s = cls(**spec)
        if s.max_epochs < 1 or s.batch_size < 1 or not s.lr > 0:
            raise ConfigError(f"training: need max_epochs >= 1, batch_size >= 1, lr > 0 (got {s.max_epochs}, {s.batch_size}, {s.lr})")
        if not (0 < s.test_fraction < 1 and 0 < s.val_fraction < 1 and s.val_fraction + s.test_fraction < 1):
            raise ConfigError("training: val_fraction and test_fraction must be in (0, 1) with a sum below 1")
        return s

    @property
    def model(self) -> dict:
        return {"channels": self.channels, "n_conv": self.n_conv, "head_channels": self.head_channels, "hidden": self.hidden}


def expected_layout(exp: Experiment) -> FeatureLayout:
    """The feature layout a surrogate of this experiment must have."""
    r, d = exp.reference, exp.data
    return FeatureLayout(r.n_cols, r.n_rows, d.n_points, d.frequency_hz, d.amplitude_mm)


def train(exp: Experiment, data_dirs: list[str | Path], out: str | Path, settings: TrainSettings, resume: bool = False, progress: bool = True,
          accelerator: str = "cpu", devices: int | str = 1, strategy: str = "auto", num_nodes: int = 1) -> tuple[SurrogateModule, pl.Trainer]:
    """Fit a surrogate on the dataset folders ``data_dirs``; logs (CSV, TensorBoard) and checkpoints under ``out``.

    ``resume`` continues from ``out/checkpoints/last.ckpt`` (epoch, optimiser and scheduler state),
    with the same deterministic split. Multi-GPU/multi-node: pass e.g. ``accelerator="gpu",
    devices=4, strategy="ddp", num_nodes=2``.
    """
    from pytorch_lightning.callbacks import ModelCheckpoint
    from pytorch_lightning.loggers import CSVLogger, TensorBoardLogger

    out = Path(out)
    pl.seed_everything(settings.seed, workers=True)
    dm = SurrogateData(data_dirs, settings.batch_size, settings.seed, settings.val_fraction, settings.test_fraction)
    dm.setup()
    layout = expected_layout(exp)
    if dm.manifest["grid"] != [layout.n_cols, layout.n_rows] or dm.manifest["n_points"] != layout.n_points:
        raise ConfigError(f"{data_dirs}: dataset grid {dm.manifest['grid']} / {dm.manifest['n_points']} points does not match the config's"
                          f" {[layout.n_cols, layout.n_rows]} / {layout.n_points}")
    split = {"seed": settings.seed, "val_fraction": settings.val_fraction, "test_fraction": settings.test_fraction}
    provenance = {"config": str(exp.path), "data_dirs": dm.roots, "config_hashes": dm.config_hashes,
                  "simulator_version": dm.manifest["simulator_version"], "n_samples": len(dm.arrays["valid"])}
    module = SurrogateModule(layout.to_dict(), exp.reference.corners.tolist(), settings.model, settings.lr, settings.weight_decay, settings.max_epochs,
                             split, provenance)
    corners, _, amps, traj = dm.tensors("train")
    module.set_normalisation(corners, traj, amps)
    last = out / "checkpoints" / "last.ckpt"
    ckpt = ModelCheckpoint(dirpath=out / "checkpoints", filename="best", monitor="val_rmse_mm", mode="min", save_last=True)
    trainer = pl.Trainer(
        max_epochs=settings.max_epochs, accelerator=accelerator, devices=devices, strategy=strategy, num_nodes=num_nodes,
        deterministic=True, default_root_dir=out, callbacks=[ckpt], enable_progress_bar=progress, log_every_n_steps=10,
        logger=[CSVLogger(out, name="logs"), TensorBoardLogger(out, name="tensorboard")],
    )
    trainer.fit(module, datamodule=dm, ckpt_path=str(last) if resume and last.exists() else None)
    return module, trainer


def load_surrogate(path: str | Path, expected: FeatureLayout | None = None, map_location: str = "cpu") -> SurrogateModule:
    """Load a checkpoint (Lightning ``.ckpt``, or one of :func:`export_weights`) in eval mode; with
    ``expected``, check its grid, points and feature layout first and refuse a mismatch with a
    :class:`SurrogateError`. A file that is no surrogate checkpoint (corrupt, truncated, another
    model's) is refused with a :class:`SurrogateError` too."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"checkpoint {path} does not exist")
    if not path.is_file():
        raise ConfigError(f"checkpoint {path} is not a file")
    try:
        raw = torch.load(path, map_location=map_location, weights_only=False)
        hp = raw["hyper_parameters"]
        layout = FeatureLayout.from_dict(hp["layout"])
    except (pickle.UnpicklingError, KeyError, TypeError, ValueError, RuntimeError, EOFError, AttributeError) as exc:
        raise SurrogateError(f"{path} is not a metarobo surrogate checkpoint ({type(exc).__name__}: {exc})") from exc
    if expected is not None:
        layout.check(expected, str(path))
    try:
        module = SurrogateModule(**hp)
        module.load_state_dict(raw["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise SurrogateError(f"{path}: its weights do not fit its hyperparameters ({type(exc).__name__}: {exc})") from exc
    return module.eval()


def export_weights(module: SurrogateModule, path: str | Path) -> None:
    """Write a small Lightning checkpoint (hyperparameters, weights and the Lightning version; no
    optimiser state) that both :func:`load_surrogate` and Lightning's own
    ``SurrogateModule.load_from_checkpoint`` read."""
    torch.save({"pytorch-lightning_version": pl.__version__, "hyper_parameters": dict(module.hparams), "state_dict": module.state_dict()}, Path(path))
