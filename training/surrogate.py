"""Training of the learned trajectory surrogate (the model, its feature layout, loading and
inference live in :mod:`metarobo.surrogate`; see that module for what the features and targets are).

Training is a Lightning module (:class:`SurrogateModule`: :class:`metarobo.surrogate.SurrogatePredictor`
plus the training steps) and datamodule (:class:`SurrogateData`); :func:`train` runs it with
deterministic seeds, CSV and TensorBoard logs and checkpoints (last + best), resumes from
``last.ckpt``, and takes any Lightning accelerator/strategy (``ddp``) and device/node count without
code changes. :func:`export_weights` writes the small checkpoint that both
:func:`metarobo.surrogate.load_surrogate` and Lightning's ``SurrogateModule.load_from_checkpoint``
read. ``load_surrogate``, ``FeatureLayout``, ``SurrogateError`` and ``expected_layout`` are
re-exported here for existing callers.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytorch_lightning as pl
import torch
from torch import nn

from metarobo.errors import ConfigError
from metarobo.surrogate.experiment import Experiment
from metarobo.surrogate.model import (  # noqa: F401  (re-exported: inference lives in the library)
    CHANNELS,
    GLOBALS,
    LAYOUT_VERSION,
    FeatureLayout,
    GridCNN,
    SurrogateError,
    SurrogatePredictor,
    expected_layout,
    load_surrogate,
)
from training.dataset import load_datasets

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
    "is_launching_process",
    "load_surrogate",
    "monitored_metric",
    "split_indices",
    "train",
    "trajectory_rmse_mm",
]


def monitored_metric(layout: FeatureLayout) -> str:
    """The validation metric the best checkpoint is chosen by: the path RMSE (mm), or the first named output's RMSE."""
    return f"val_rmse_{layout.outputs[0]}" if layout.outputs else "val_rmse_mm"


def trajectory_rmse_mm(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """RMS Euclidean point error (mm) over all samples and phase points of ``(B, n, 2)`` paths."""
    return (pred - true).pow(2).sum(-1).mean().sqrt()


class SurrogateModule(SurrogatePredictor, pl.LightningModule):
    """The surrogate in training: :class:`metarobo.surrogate.SurrogatePredictor` (network,
    normalisation buffers, layout, :meth:`predict_mm`) with Lightning's training, validation and
    test steps and optimiser; its checkpoints load with :func:`metarobo.surrogate.load_surrogate`."""

    def __init__(self, layout: dict, reference_corners: list, model: dict | None = None, lr: float = 2e-3, weight_decay: float = 1e-5,
                 max_epochs: int = 100, split: dict | None = None, provenance: dict | None = None) -> None:
        super().__init__()
        self.save_hyperparameters()
        self._build(layout, reference_corners, model)

    # --- training
    def _step(self, batch, stage: str) -> torch.Tensor:
        corners, f, a, traj = batch
        out = self(corners, f, a)
        loss = nn.functional.mse_loss(out, (self.target(traj, a) - self.y_mean) / self.y_std)
        self.log(f"{stage}_loss", loss, prog_bar=stage != "train", on_epoch=True, on_step=False, sync_dist=True, batch_size=len(traj))
        if self.layout.outputs:  # one RMSE per named output, in its unit (the first is the monitored one)
            err = (out * self.y_std + self.y_mean - traj).pow(2).mean(0).sqrt()
            for j, name in enumerate(self.layout.outputs):
                self.log(f"{stage}_rmse_{name}", err[j], prog_bar=stage == "val" and j == 0, on_epoch=True, on_step=False, sync_dist=True,
                         batch_size=len(traj))
            return loss
        pred = (out * self.y_std + self.y_mean).reshape_as(traj) * a[:, None, None]
        self.log(f"{stage}_rmse_mm", trajectory_rmse_mm(pred, traj), prog_bar=stage == "val", on_epoch=True, on_step=False, sync_dist=True,
                 batch_size=len(traj))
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
    sample in its split. Pass the design index (``design_index`` of :func:`training.dataset.load_dataset`)
    to keep the samples of one design (its drives) in one split."""
    part = np.zeros(len(sample_index), dtype=int) if part is None else np.asarray(part)
    u = np.empty(len(sample_index))
    for p in np.unique(part):
        sel = part == p
        u[sel] = np.random.default_rng([seed, 7, int(p)]).random(int(sample_index[sel].max()) + 1)[sample_index[sel]]
    return {"test": np.flatnonzero(u < test_fraction), "val": np.flatnonzero((u >= test_fraction) & (u < test_fraction + val_fraction)),
            "train": np.flatnonzero(u >= test_fraction + val_fraction)}


class SurrogateData(pl.LightningDataModule):
    """Valid samples of one or more dataset folders of a scene as tensors (corners, f, A,
    trajectory), split by :func:`split_indices`; with ``outputs`` (names of dataset arrays, e.g. the
    walker's ``velocity_mm_s``, ``overlap_mm``) the target is those scalars ``(B, n_outputs)``."""

    def __init__(self, roots: list[str | Path], batch_size: int = 64, seed: int = 0, val_fraction: float = 0.1, test_fraction: float = 0.1,
                 outputs: tuple[str, ...] = ()) -> None:
        super().__init__()
        self.outputs = tuple(outputs)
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
        missing = [k for k in self.outputs if k not in arrays]
        if missing:
            raise ConfigError(f"{self.roots}: the surrogate predicts {list(self.outputs)} but the dataset has no {missing} (another quantity?)")
        keep = arrays["valid"].astype(bool)
        self.arrays = {k: v[keep] for k, v in arrays.items()}
        if not len(self.arrays["valid"]):
            raise ConfigError(f"{self.roots} hold no valid samples")
        self.splits = split_indices(self.arrays["design_index"], self.seed, self.val_fraction, self.test_fraction, self.arrays["part"])
        empty = [name for name, idx in self.splits.items() if not len(idx)]
        if empty:
            raise ConfigError(f"{self.roots}: the {', '.join(empty)} split(s) are empty with {len(self.arrays['valid'])} valid samples;"
                              " generate more samples or change training.val_fraction/test_fraction")

    def tensors(self, split: str) -> tuple[torch.Tensor, ...]:
        idx = self.splits[split]
        a = self.arrays
        target = np.stack([a[k][idx] for k in self.outputs], -1) if self.outputs else a["trajectory"][idx]
        return (torch.as_tensor(a["corners"][idx], dtype=torch.float32), torch.as_tensor(a["frequency_hz"][idx], dtype=torch.float32),
                torch.as_tensor(a["amplitude_mm"][idx], dtype=torch.float32), torch.as_tensor(target, dtype=torch.float32))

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


def train(exp: Experiment, data_dirs: list[str | Path], out: str | Path, settings: TrainSettings, resume: bool = False, progress: bool = True,
          accelerator: str = "cpu", devices: int | str = 1, strategy: str = "auto", num_nodes: int = 1) -> tuple[SurrogateModule, pl.Trainer]:
    """Fit a surrogate on the dataset folders ``data_dirs``; logs (CSV, TensorBoard) and checkpoints under ``out``.

    ``resume`` continues from ``out/checkpoints/last.ckpt`` (epoch, optimiser and scheduler state),
    with the same deterministic split. Several processes: ``strategy="ddp"`` with ``devices`` processes
    per node on ``num_nodes`` nodes, CPU (gloo) or ``accelerator="gpu"`` (nccl) from the same code.
    ``settings.batch_size`` is the global batch: each of the ``world_size`` processes takes
    ``batch_size / world_size`` samples per step (it must divide), so the optimisation, and the
    validation loss after an epoch, do not depend on the process count beyond the sampler's order.
    """
    from pytorch_lightning.callbacks import ModelCheckpoint
    from pytorch_lightning.loggers import CSVLogger, TensorBoardLogger

    out = Path(out)
    pl.seed_everything(settings.seed, workers=True)
    layout = expected_layout(exp)
    dm = SurrogateData(data_dirs, settings.batch_size, settings.seed, settings.val_fraction, settings.test_fraction, layout.outputs)
    dm.setup()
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
    ckpt = ModelCheckpoint(dirpath=out / "checkpoints", filename="best", monitor=monitored_metric(layout), mode="min", save_last=True)
    trainer = pl.Trainer(
        max_epochs=settings.max_epochs, accelerator=accelerator, devices=devices, strategy=strategy, num_nodes=num_nodes,
        deterministic=True, default_root_dir=out, callbacks=[ckpt], enable_progress_bar=progress, log_every_n_steps=10,
        logger=[CSVLogger(out, name="logs"), TensorBoardLogger(out, name="tensorboard")],
    )
    if settings.batch_size % trainer.world_size:
        raise ConfigError(f"training.batch_size {settings.batch_size} is the global batch; it must be a multiple of the {trainer.world_size} processes")
    dm.batch_size = settings.batch_size // trainer.world_size
    trainer.fit(module, datamodule=dm, ckpt_path=str(last) if resume and last.exists() else None)
    return module, trainer


def is_launching_process() -> bool:
    """True in the process a user started on the first node, False in the processes that DDP's
    launcher starts (``LOCAL_RANK`` > 0) and on the other nodes (``NODE_RANK`` > 0): only the first
    prepares the output folder (the others rerun the same command line and must not move it aside)."""
    import os

    return os.environ.get("LOCAL_RANK", "0") == "0" and os.environ.get("NODE_RANK", "0") == "0"


def export_weights(module: SurrogatePredictor, path: str | Path) -> None:
    """Write a small Lightning checkpoint (hyperparameters, weights and the Lightning version; no
    optimiser state) that both :func:`load_surrogate` and Lightning's own
    ``SurrogateModule.load_from_checkpoint`` read."""
    torch.save({"pytorch-lightning_version": pl.__version__, "hyper_parameters": dict(module.hparams), "state_dict": module.state_dict()}, Path(path))
