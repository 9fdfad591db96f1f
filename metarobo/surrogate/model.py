"""The learned surrogate of the endeffector's limit-cycle trajectory: (design, f, A) -> (n, 2) mm;
its feature layout, network, loading and inference (training lives in ``training/surrogate.py``).

Features (layout version :data:`LAYOUT_VERSION`): the design as a 2-D grid of blocks
``(n_rows, n_cols)`` with 8 channels, the corner offsets (mm) of each block from the reference
rotating-squares design (corners 0..3, x then y), standardised per channel; the drive frequency (Hz)
and amplitude (mm) mapped linearly from the dataset ranges to ``[-1, 1]``, fed both as constant
grid channels and to the head. Layout version 2 (:data:`SCALED_LAYOUT_VERSION`, datasets drawn
over several spacings) first divides each design by its scale against the reference, the
least-squares ratio of its block centroids to the reference's (a rotating-squares design of
spacing a is the reference scaled by a / a_ref), and adds that spacing (mm, ``scale * a_ref``)
as a third global; the grid channels are then the offsets of the scaled-back design, a few mm
at most, not the tens of mm that the spacing alone moves the far corners. Target: the last-period trajectory divided by the amplitude (the
response is nearly linear in A), standardised per output. The model (:class:`GridCNN`) is a small
residual CNN over the grid followed by an MLP on the flattened grid (block positions matter: the
clamps, drive and endeffector sit at fixed places), so it is differentiable in corners, f and A.
Layout version 3 (:data:`WALKER_LAYOUT_VERSION`, ``outputs`` set) has the features of version 1 and
predicts named scalars instead of a path (the walker's velocity mm/s and overlap mm,
:data:`WALKER_OUTPUTS`), standardised per output and not divided by the amplitude
(:meth:`SurrogatePredictor.predict_outputs`).

:class:`SurrogatePredictor` holds the network, the normalisation buffers and the feature maps; it is
shared by the inference module :class:`Surrogate` (a plain ``nn.Module``, what :func:`load_surrogate`
returns) and the Lightning module that trains it (``training.surrogate.SurrogateModule``), so both
have the same state-dict keys and a checkpoint of either loads into the other. :func:`load_surrogate`
refuses, with a :class:`SurrogateError` naming the difference, a checkpoint made for another grid,
number of points or feature layout.
"""

from __future__ import annotations

import pickle
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from metarobo.errors import ConfigError

__all__ = [
    "CHANNELS",
    "GLOBALS",
    "LAYOUT_VERSION",
    "SCALED_GLOBALS",
    "SCALED_LAYOUT_VERSION",
    "WALKER_LAYOUT_VERSION",
    "WALKER_OUTPUTS",
    "FeatureLayout",
    "GridCNN",
    "HyperParameters",
    "Surrogate",
    "SurrogateError",
    "SurrogatePredictor",
    "expected_layout",
    "load_surrogate",
]

#: version of the feature/target layout; a checkpoint of another version is refused
LAYOUT_VERSION = 1
#: the layout with the spacing as a global (``FeatureLayout.spacing_mm`` set)
SCALED_LAYOUT_VERSION = 2
CHANNELS = tuple(f"d{xy}{c}" for c in range(4) for xy in "xy")
GLOBALS = ("frequency_hz", "amplitude_mm")
SCALED_GLOBALS = (*GLOBALS, "spacing_mm")
#: the layout of a walker-velocity surrogate (``FeatureLayout.outputs`` set): scalars, not a path
WALKER_LAYOUT_VERSION = 3
#: what a walker-velocity surrogate predicts: mean forward velocity (mm/s) and overlap penetration (mm)
WALKER_OUTPUTS = ("velocity_mm_s", "overlap_mm")


class SurrogateError(ConfigError):
    """A checkpoint that does not fit the scene or feature layout it is used with."""


@dataclass(frozen=True)
class FeatureLayout:
    """What a checkpoint's inputs and outputs mean: grid, phase samples, channel and global names,
    the input ranges (Hz, mm; ``spacing_mm`` only in the scaled layout, version 2) and the layout version."""

    n_cols: int
    n_rows: int
    n_points: int
    frequency_hz: tuple[float, float]
    amplitude_mm: tuple[float, float]
    channels: tuple[str, ...] = CHANNELS
    globals_: tuple[str, ...] = GLOBALS
    version: int = LAYOUT_VERSION
    spacing_mm: tuple[float, float] | None = None
    outputs: tuple[str, ...] = ()

    @property
    def n_outputs(self) -> int:
        """Network outputs: ``2 n_points`` path coordinates, or one per named output."""
        return len(self.outputs) or 2 * self.n_points

    @classmethod
    def of(cls, n_cols: int, n_rows: int, n_points: int, frequency_hz: tuple[float, float], amplitude_mm: tuple[float, float],
           spacing_mm: tuple[float, float] | None = None, outputs: tuple[str, ...] = ()) -> FeatureLayout:
        """The layout of this code for these sizes and ranges: version 1, with a spacing range the
        scaled version 2, with named scalar ``outputs`` version 3."""
        if outputs:
            return cls(n_cols, n_rows, n_points, frequency_hz, amplitude_mm, version=WALKER_LAYOUT_VERSION, outputs=tuple(outputs))
        if spacing_mm is None:
            return cls(n_cols, n_rows, n_points, frequency_hz, amplitude_mm)
        return cls(n_cols, n_rows, n_points, frequency_hz, amplitude_mm, CHANNELS, SCALED_GLOBALS, SCALED_LAYOUT_VERSION, spacing_mm)

    def to_dict(self) -> dict:
        out = {"n_cols": self.n_cols, "n_rows": self.n_rows, "n_points": self.n_points, "frequency_hz": list(self.frequency_hz),
               "amplitude_mm": list(self.amplitude_mm), "channels": list(self.channels), "globals": list(self.globals_), "version": self.version}
        if self.spacing_mm is not None:
            out["spacing_mm"] = list(self.spacing_mm)
        if self.outputs:
            out["outputs"] = list(self.outputs)
        return out

    @classmethod
    def from_dict(cls, d: dict) -> FeatureLayout:
        spacing = tuple(d["spacing_mm"]) if d.get("spacing_mm") is not None else None
        return cls(int(d["n_cols"]), int(d["n_rows"]), int(d["n_points"]), tuple(d["frequency_hz"]), tuple(d["amplitude_mm"]),
                   tuple(d["channels"]), tuple(d["globals"]), int(d["version"]), spacing, tuple(d.get("outputs", ())))

    def check(self, expected: FeatureLayout, source: str) -> None:
        """Raise :class:`SurrogateError` naming every difference to ``expected``."""
        diffs = []
        if (self.n_cols, self.n_rows) != (expected.n_cols, expected.n_rows):
            diffs.append(f"it was trained for a {self.n_cols} x {self.n_rows} grid, the scene is {expected.n_cols} x {expected.n_rows}")
        if self.n_points != expected.n_points:
            diffs.append(f"it predicts {self.n_points} phase samples, the scene's targets have {expected.n_points}")
        if self.outputs != expected.outputs:
            diffs.append(f"it predicts {list(self.outputs) or 'a path'}, this scene needs {list(expected.outputs) or 'a path'}")
        if self.version != expected.version or self.channels != expected.channels or self.globals_ != expected.globals_:
            diffs.append(f"its feature layout (version {self.version}, channels {list(self.channels)}, globals {list(self.globals_)}) is not"
                         f" this code's (version {expected.version}, channels {list(expected.channels)}, globals {list(expected.globals_)})")
        if diffs:
            raise SurrogateError(f"checkpoint {source} does not fit: " + "; ".join(diffs))


class GridCNN(nn.Module):
    """Residual CNN over the block grid + MLP head.

    Input: grid features ``(B, 8, n_rows, n_cols)`` (standardised offsets) and globals ``(B, n_globals)``
    (in ``[-1, 1]``); output ``(B, 2 n_points)`` standardised trajectory/amplitude (or ``(B, n_outputs)``
    standardised scalars).
    """

    def __init__(self, n_cols: int, n_rows: int, n_points: int, channels: int = 48, n_conv: int = 4, head_channels: int = 16, hidden: int = 256,
                 n_globals: int = len(GLOBALS), n_outputs: int | None = None) -> None:
        super().__init__()
        n_in = len(CHANNELS) + n_globals
        self.stem = nn.Sequential(nn.Conv2d(n_in, channels, 3, padding=1), nn.GELU())
        self.blocks = nn.ModuleList(nn.Sequential(nn.Conv2d(channels, channels, 3, padding=1), nn.GELU()) for _ in range(n_conv - 1))
        self.reduce = nn.Sequential(nn.Conv2d(channels, head_channels, 1), nn.GELU())
        self.head = nn.Sequential(
            nn.Linear(head_channels * n_cols * n_rows + n_globals, hidden), nn.GELU(),
            nn.Linear(hidden, hidden), nn.GELU(),
            nn.Linear(hidden, 2 * n_points if n_outputs is None else n_outputs),
        )

    def forward(self, grid: torch.Tensor, glob: torch.Tensor) -> torch.Tensor:
        g = glob[:, :, None, None].expand(-1, -1, *grid.shape[-2:])
        h = self.stem(torch.cat([grid, g], 1))
        for block in self.blocks:
            h = h + block(h)
        h = self.reduce(h).flatten(1)
        return self.head(torch.cat([h, glob], 1))


class SurrogatePredictor:
    """Inference half of a surrogate module (mixed into an ``nn.Module``): the network, the
    normalisation buffers and the layout; :meth:`predict_mm` maps designs ``(B, n_blocks, 4, 2)``
    mm, f ``(B,)`` Hz and A ``(B,)`` mm to trajectories ``(B, n, 2)`` mm, differentiably."""

    layout: FeatureLayout
    net: GridCNN
    __call__: Callable[..., torch.Tensor]  # the nn.Module it is mixed into
    reference: torch.Tensor
    x_mean: torch.Tensor
    x_std: torch.Tensor
    y_mean: torch.Tensor
    y_std: torch.Tensor

    def _build(self, layout: dict, reference_corners: list, model: dict | None) -> None:
        """Create the network and the buffers (called by the module's ``__init__``)."""
        module: Any = self
        self.layout = FeatureLayout.from_dict(layout)
        L = self.layout
        self.net = GridCNN(L.n_cols, L.n_rows, L.n_points, n_globals=len(L.globals_), n_outputs=L.n_outputs, **(model or {}))
        module.register_buffer("reference", torch.as_tensor(np.asarray(reference_corners), dtype=torch.float32))
        module.register_buffer("x_mean", torch.zeros(len(CHANNELS)))
        module.register_buffer("x_std", torch.ones(len(CHANNELS)))
        module.register_buffer("y_mean", torch.zeros(L.n_outputs))
        module.register_buffer("y_std", torch.ones(L.n_outputs))

    # --- features
    def scale(self, corners: torch.Tensor) -> torch.Tensor:
        """``(B,)``: each design's size against the reference, the least-squares ratio of its block
        centroids to the reference's (1 in the unscaled layout, version 1)."""
        c = corners.to(self.reference)
        if self.layout.spacing_mm is None:
            return c.new_ones(c.shape[0])
        ref = self.reference.mean(-2)
        return (c.mean(-2) * ref).sum((-1, -2)) / ref.pow(2).sum()

    def offsets(self, corners: torch.Tensor, scale: torch.Tensor | None = None) -> torch.Tensor:
        """Corner offsets ``(B, n_blocks * 8)`` mm of designs ``(B, n_blocks, 4, 2)`` mm from the
        reference, each design first divided by its :meth:`scale` (or the given one)."""
        c = corners.to(self.reference)
        if self.layout.spacing_mm is not None:
            c = c / (self.scale(c) if scale is None else scale)[:, None, None, None]
        return (c - self.reference).reshape(c.shape[0], -1, 8)

    def grid_features(self, corners: torch.Tensor, scale: torch.Tensor | None = None) -> torch.Tensor:
        """Standardised corner offsets ``(B, 8, n_rows, n_cols)`` of designs ``(B, n_blocks, 4, 2)`` mm."""
        L = self.layout
        off = self.offsets(corners, scale).reshape(corners.shape[0], L.n_rows, L.n_cols, 8)
        return ((off - self.x_mean) / self.x_std).permute(0, 3, 1, 2)

    def global_features(self, frequency_hz: torch.Tensor, amplitude_mm: torch.Tensor, corners: torch.Tensor | None = None,
                        scale: torch.Tensor | None = None) -> torch.Tensor:
        """Globals ``(B, n_globals)`` in ``[-1, 1]`` over the layout's ranges: f, A and (scaled layout,
        from ``corners`` or their precomputed ``scale``) the spacing (mm)."""
        (f0, f1), (a0, a1) = self.layout.frequency_hz, self.layout.amplitude_mm
        f = 2 * (frequency_hz.to(self.reference) - f0) / max(f1 - f0, 1e-9) - 1
        a = 2 * (amplitude_mm.to(self.reference) - a0) / max(a1 - a0, 1e-9) - 1
        if self.layout.spacing_mm is None:
            return torch.stack([f, a], -1)
        if scale is None:
            if corners is None:
                raise SurrogateError("this surrogate's globals include the spacing: pass the designs' corners")
            scale = self.scale(corners)
        s0, s1 = self.layout.spacing_mm
        ref = self.reference.mean(-2)
        spacing = scale * (ref[1] - ref[0]).norm()  # blocks 0 and 1 are neighbours, one spacing apart
        return torch.stack([f, a, 2 * (spacing - s0) / max(s1 - s0, 1e-9) - 1], -1)

    def set_normalisation(self, corners: torch.Tensor, trajectory: torch.Tensor, amplitude_mm: torch.Tensor) -> None:
        """Per-channel input and per-output target statistics from training data (mm; ``trajectory``
        is the ``(B, n_outputs)`` scalars of a layout with ``outputs``)."""
        off = self.offsets(corners)
        self.x_mean.copy_(off.mean((0, 1)))
        self.x_std.copy_(off.std((0, 1)).clamp_min(1e-6))
        y = self.target(trajectory, amplitude_mm)
        self.y_mean.copy_(y.mean(0))
        self.y_std.copy_(y.std(0).clamp_min(1e-6))

    def forward(self, corners: torch.Tensor, frequency_hz: torch.Tensor, amplitude_mm: torch.Tensor) -> torch.Tensor:
        """Standardised outputs ``(B, 2 n)``."""
        scale = self.scale(corners) if self.layout.spacing_mm is not None else None  # once for both
        return self.net(self.grid_features(corners, scale), self.global_features(frequency_hz, amplitude_mm, corners, scale))

    def target(self, truth: torch.Tensor, amplitude_mm: torch.Tensor) -> torch.Tensor:
        """The unstandardised network target ``(B, n_outputs)`` of true trajectories ``(B, n, 2)`` mm
        (divided by the amplitude) or, with ``outputs``, of true scalars ``(B, n_outputs)`` (as they are)."""
        if self.layout.outputs:
            return truth.to(self.reference).reshape(len(truth), -1)
        return (truth.to(self.reference) / amplitude_mm.to(self.reference)[:, None, None]).reshape(len(truth), -1)

    def predict_outputs(self, corners: torch.Tensor, frequency_hz: torch.Tensor, amplitude_mm: torch.Tensor) -> torch.Tensor:
        """The named scalars ``(B, n_outputs)`` of a layout with ``outputs`` (for the walker: velocity
        mm/s, overlap mm), differentiable in all inputs."""
        if not self.layout.outputs:
            raise SurrogateError("this surrogate predicts paths (predict_mm), not named outputs")
        return self(corners, frequency_hz, amplitude_mm) * self.y_std + self.y_mean

    def predict_mm(self, corners: torch.Tensor, frequency_hz: torch.Tensor, amplitude_mm: torch.Tensor) -> torch.Tensor:
        """Trajectories ``(B, n, 2)`` mm (differentiable in all inputs)."""
        if self.layout.outputs:
            raise SurrogateError(f"this surrogate predicts {list(self.layout.outputs)} (predict_outputs), not paths")
        y = self(corners, frequency_hz, amplitude_mm) * self.y_std + self.y_mean
        return y.reshape(len(y), self.layout.n_points, 2) * amplitude_mm.to(y)[:, None, None]


class HyperParameters(dict):
    """The constructor arguments of a surrogate module, also readable as attributes (as
    Lightning's ``hparams``)."""

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None


class Surrogate(SurrogatePredictor, nn.Module):
    """A trained surrogate for inference: the network and normalisation of a checkpoint, with its
    hyperparameters (``hparams``: layout, reference corners, model sizes and what training recorded:
    optimiser settings, split, provenance). Takes the training module's constructor arguments."""

    def __init__(self, layout: dict, reference_corners: list, model: dict | None = None, **training: Any) -> None:
        super().__init__()
        self.hparams = HyperParameters(layout=layout, reference_corners=reference_corners, model=model, **training)
        self._build(layout, reference_corners, model)


def expected_layout(exp) -> FeatureLayout:
    """The feature layout a surrogate of this experiment (:class:`metarobo.surrogate.experiment.Experiment`) must have."""
    r, d = exp.reference, exp.data
    spacing = None if d.spacings_mm is None else (min(d.spacings_mm), max(d.spacings_mm))
    outputs = WALKER_OUTPUTS if d.quantity == "walker_velocity" else ()
    return FeatureLayout.of(r.n_cols, r.n_rows, d.n_points, d.frequency_hz, d.amplitude_mm, spacing, outputs)


def load_surrogate(path: str | Path, expected: FeatureLayout | None = None, map_location: str = "cpu") -> Surrogate:
    """Load a checkpoint (Lightning ``.ckpt``, or one of ``training.surrogate.export_weights``) as a
    :class:`Surrogate` in eval mode; with ``expected``, check its grid, points and feature layout first and refuse a mismatch with a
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
        module = Surrogate(**hp)
        module.load_state_dict(raw["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise SurrogateError(f"{path}: its weights do not fit its hyperparameters ({type(exc).__name__}: {exc})") from exc
    return module.eval()
