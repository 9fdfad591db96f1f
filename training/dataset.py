"""Surrogate training data: sampled designs and drives, simulated in batches, stored in shards.

A dataset is a folder::

    DATA/manifest.json                       config hash, seed, ranges, simulator version, step
    DATA/shard-000-of-004/batch-000000.npz   one simulated batch (all samples of one drive frequency)
    DATA/shard-001-of-004/batch-000001.npz   ...

Sample ``j`` belongs to batch ``k = j // batch_size``; batch ``k`` belongs to shard ``k % N`` of
``--shard i/N``. Every batch's parameters (drive frequency, amplitudes, designs) are drawn from
``numpy.random.default_rng([seed, k])``, so any shard, resumed or rerun, reproduces exactly the same
samples and no sample is simulated twice: a batch whose file exists and validates is skipped, a
batch file is written atomically (temporary file + rename) and carries the config hash and its
batch index. Loading checks every file: a corrupt (unreadable), mismatched (other config hash or
grid) or misplaced batch raises :class:`DatasetError` naming the file.

What a sample holds (units mm, Hz, s):

* ``corners`` ``(n_blocks, 4, 2)`` mm: the design (rotating squares at an angle from
  ``angles_deg``, plus a random smooth + independent corner perturbation of scale ``scale_mm``,
  redrawn until it meets the manufacturability constraints; or a design visited by an
  optimisation run, from a ``history.jsonl``, plus a small perturbation);
* ``frequency_hz``, ``amplitude_mm``: the drive (one frequency per batch, one amplitude per sample);
* ``trajectory`` ``(n, 2)`` mm: the endeffector's displacement at the last simulated period's drive
  phases ``2 pi i / n`` (as :func:`metarobo.paths.simulate_phases` samples it for the costs);
* ``previous`` ``(n, 2)`` mm: the same phases one period earlier; ``periodicity_mm`` is the RMS
  difference of the two (0 on a limit cycle);
* ``signed_area_mm2`` (positive = counter-clockwise), ``size_mm`` (RMS radius about the mean) and
  ``costs_mm`` (Eq. 1 cost against each condition's target of the scene config);
* ``valid``: False where the simulation failed (then the arrays are NaN).

A ``quantity: walker_velocity`` dataset (the walker of a velocity config on the floor, designs
drawn in the ``max_shift_mm`` box of its start design, its horizon, samples per period and
precision) adds ``velocity_mm_s`` (mean forward body velocity over the config's
``velocity.n_cycles`` last periods, mm/s) and ``overlap_mm`` (the penetration measure of
``optimizer.overlap_penalty``, mm), and its ``trajectory`` / ``previous`` are the foot relative to
the body (mm), from :func:`metarobo.walker.velocity_batch`: one frequency per batch, so a sample has
a single run's output times and step (the batch's rounding differs, which on the floor grows to
the noise floor that ``metarobo surrogate eval`` measures).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from metarobo.cluster import ClusterSpec, session
from metarobo.config import simulation_section
from metarobo.errors import ConfigError, SimulationError
from metarobo.geometry import Design
from metarobo.optimize import conditions_from_config
from metarobo.options import Checks, SaveAt, Solver
from metarobo.outputs import write_json
from metarobo.paths import l2_cost, sample_times, signed_area, with_actuation
from metarobo.scene import Scene
from metarobo.shards import write_npz
from metarobo.simulate import simulate, stable_step
from metarobo.surrogate.experiment import (  # noqa: F401  (re-exported: the dataset's settings live in the library)
    DTYPES,
    FREQUENCY_SAMPLING,
    NOT_SAMPLE_KEYS,
    DatasetConfig,
    Experiment,
    family_bases,
    load_experiment,
    portable_scene_cfg,
    rotating_reference,
)
from metarobo.surrogate.sampling import cosine_modes, draw_candidates, feasible, smooth_field  # noqa: F401  (re-exported)
from metarobo.system import System
from metarobo.walker import VelocityProblem, velocity_batch, velocity_problem_from_config

__all__ = [
    "DatasetConfig",
    "DatasetError",
    "SampleBatch",
    "cosine_modes",
    "draw_candidates",
    "feasible",
    "generate",
    "load_dataset",
    "load_datasets",
    "load_experiment",
    "parse_shard",
    "dataset_step",
    "sample_batch",
    "simulate_batch",
    "simulate_dataset_batch",
    "simulator_version",
]

MANIFEST = "manifest.json"
FORMAT_VERSION = 1
#: source codes stored per sample
SOURCES = ("rotating_squares", "history")
#: files whose content defines the simulator (their hash is the manifest's simulator version)
_SIMULATOR_FILES = ("simulate.py", "integrate.py", "system.py", "dofs.py", "actuation.py", "signals.py", "geometry.py", "kinematics.py")
_MAX_REDRAWS = 50
_ARRAYS = ("corners", "frequency_hz", "amplitude_mm", "angle_deg", "scale_mm", "source", "trajectory", "previous",
           "periodicity_mm", "signed_area_mm2", "size_mm", "costs_mm", "valid")


#: arrays of datasets drawn over several hinge ratios or spacings (the start family of each sample)
_FAMILY_ARRAYS = ("hinge_ratio", "spacing_mm")
#: arrays of a ``quantity: walker_velocity`` dataset: mean forward velocity (mm/s), overlap penetration (mm)
WALKER_ARRAYS = ("velocity_mm_s", "overlap_mm")


class DatasetError(ConfigError):
    """A dataset folder that cannot be used as asked: corrupt or mismatched files, another config."""


def simulator_version() -> str:
    """metarobo's version and a short hash of the simulator's source files."""
    from importlib.metadata import version

    import metarobo

    root = Path(metarobo.__file__).parent
    h = hashlib.sha256()
    for name in _SIMULATOR_FILES:
        h.update((root / name).read_bytes())
    for p in sorted((root / "effects").glob("*.py")):
        h.update(p.read_bytes())
    return f"{version('metarobo')}+{h.hexdigest()[:12]}"


def config_hash(exp: Experiment) -> str:
    """sha256 (hex, 16 digits) of the dataset settings and the scene config (what the samples mean)."""
    payload = {"format": FORMAT_VERSION, "dataset": exp.data.to_dict(), "scene": portable_scene_cfg(exp.scene_cfg)}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:16]


def van_der_corput(i: int) -> float:
    """The i-th point of the base-2 van der Corput sequence in [0, 1) (bits of i mirrored)."""
    x, scale = 0.0, 0.5
    while i:
        x += scale * (i & 1)
        i >>= 1
        scale /= 2
    return x


def history_designs(paths: tuple[str, ...], scene_cfg: dict) -> np.ndarray:
    """Corner arrays ``(m, n_blocks, 4, 2)`` of every design recorded in the given histories (design
    vectors decoded with the scene config's optimiser settings)."""
    from metarobo.optimize import load_history, problem_from_config

    problem = problem_from_config(scene_cfg)
    out = []
    for p in paths:
        records = load_history(p)
        if not records:
            raise ConfigError(f"dataset.history: {p} holds no recorded evaluations")
        for r in records:
            x = torch.as_tensor(r["x"], dtype=torch.float64)
            if x.numel() != problem.size:
                raise ConfigError(f"dataset.history: {p} records vectors of {x.numel()} entries; the scene config's problem has {problem.size}")
            out.append(problem.unpack(x)[0].corners.detach().numpy())
    return np.stack(out)


@dataclass
class SampleBatch:
    """Drawn (not yet simulated) batch: per-sample drive frequencies (Hz; one per batch with
    ``drive: sampled``) and amplitudes (mm), designs ``(B, n, 4, 2)`` mm, base angles (degrees,
    NaN for history designs), hinge ratios and spacings (mm) of the start family (NaN for history
    designs), perturbation scales (mm) and source codes (index into :data:`SOURCES`)."""

    frequency_hz: np.ndarray
    amplitude_mm: np.ndarray
    corners: np.ndarray
    angle_deg: np.ndarray
    scale_mm: np.ndarray
    source: np.ndarray
    hinge_ratio: np.ndarray
    spacing_mm: np.ndarray


def _drives(exp: Experiment, k: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    """Batch ``k``'s drives: (frequencies ``(B,)`` Hz, amplitudes ``(B,)`` mm, samples per design)."""
    d = exp.data
    n = d.batch_samples(k)
    if d.drive == "conditions":
        conds = exp.scene_cfg["conditions"]
        f = np.tile([float(c["frequency_hz"]) for c in conds], n // len(conds))
        return f, np.tile([float(c["amplitude_mm"]) for c in conds], n // len(conds)), len(conds)
    f = float(rng.uniform(*d.frequency_hz))
    if d.frequency_sampling == "van_der_corput":
        f = d.frequency_hz[0] + (d.frequency_hz[1] - d.frequency_hz[0]) * van_der_corput(k + 1)
    return np.full(n, f), rng.uniform(*d.amplitude_mm, size=n), 1


def sample_batch(exp: Experiment, k: int, history: np.ndarray | None = None) -> SampleBatch:
    """Draw batch ``k`` (deterministic in the config's seed and ``k``); every design meets the
    manufacturability constraints (the hinge-length ratio against its start family's design) and
    the ``max_shift_mm`` box around that design (a rejected perturbation is redrawn, up to 50
    times, then halved). With ``drive: conditions`` each design appears once per condition, in
    consecutive samples."""
    d = exp.data
    rng = np.random.default_rng([d.seed, k])
    freqs, amps, per_design = _drives(exp, k, rng)
    nc, nr = exp.reference.n_cols, exp.reference.n_rows
    fams = family_bases(exp)
    bases = [(fam, design.corners.numpy(), design) for fam, design in fams]
    out: dict[str, list] = {key: [] for key in ("corners", "angle", "ratio", "spacing", "scale", "source")}
    for _ in range(len(amps) // per_design):
        from_history = history is not None and len(history) and rng.uniform() < d.history_fraction
        if from_history:
            fam, base, ref = None, history[rng.integers(len(history))], exp.reference
            scale = d.history_perturbation_mm
        else:
            fam, base, ref = bases[rng.integers(len(bases))]
            scale = float(rng.uniform(0, d.max_perturbation_mm))
        for attempt in range(_MAX_REDRAWS + 8):
            s = scale if attempt < _MAX_REDRAWS else scale * 0.5 ** (attempt - _MAX_REDRAWS + 1)
            offset = (1 - d.noise_fraction) * smooth_field(rng, nc, nr, d.smooth_modes) + d.noise_fraction * rng.standard_normal(base.shape)
            cand = base + s * offset
            inside = d.max_shift_mm is None or from_history or float(np.abs(s * offset).max()) <= d.max_shift_mm
            if inside and bool(feasible(Design(torch.as_tensor(cand[None]), nc, nr), ref, d.constraints)[0]):
                break
        else:
            cand, s = base, 0.0
        nan = math.nan
        for key, value in (("corners", cand), ("angle", fam.angle_deg if fam else nan), ("ratio", fam.hinge_ratio if fam else nan),
                           ("spacing", fam.spacing_mm if fam else nan), ("scale", s),
                           ("source", SOURCES.index("history" if from_history else "rotating_squares"))):
            out[key] += [value] * per_design
    return SampleBatch(freqs, amps, np.stack(out["corners"]), np.asarray(out["angle"]), np.asarray(out["scale"]), np.asarray(out["source"]),
                       np.asarray(out["ratio"]), np.asarray(out["spacing"]))


def walker_problem(exp: Experiment, dt: float) -> VelocityProblem:
    """The velocity problem of a ``walker_velocity`` dataset's scene config at the dataset's step
    ``dt`` (s); its horizon, samples per period and precision must be the dataset's."""
    problem = velocity_problem_from_config(exp.scene_cfg)
    d, sim = exp.data, problem.sim
    have = (sim.n_periods, problem.conditions[0].target.n_points, sim.dtype)
    if have != (d.n_periods, d.n_points, d.dtype):
        raise ConfigError(f"dataset: n_periods, n_points and dtype {(d.n_periods, d.n_points, d.dtype)} must be the velocity config's"
                          f" simulation.n_periods, target.n_points and simulation.dtype {have} (the samples are its objective)")
    problem.dt = dt
    return problem


def dataset_step(exp: Experiment) -> float:
    """The dataset's fixed step (s): the scene config's ``simulation.cfl`` over the start design's
    omega_max, or, with ``dataset.cfl``, that cfl over the largest omega_max of the start families'
    designs (so every family is inside verlet's stability limit)."""
    if exp.data.cfl is None:
        return stable_step(System(exp.scene), simulation_section(exp.scene_cfg, "simulate").cfl)[0]
    return min(stable_step(System(exp.scene.replace(design=design)), exp.data.cfl)[0] for _, design in family_bases(exp))


# ---------------------------------------------------------------------------- simulation
def simulate_batch(scene: Scene, corners: torch.Tensor, frequency_hz: float, amplitude_mm: torch.Tensor,
                   n_points: int, n_periods: int, dt: float, solver: str = "verlet", compile: bool = False,
                   dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Endeffector displacement ``(B, 2, n, 2)`` mm at the drive phases of the last two of
    ``n_periods`` periods, for designs ``(B, n_blocks, 4, 2)`` mm (or one design ``(n_blocks, 4, 2)``) at one frequency (Hz) and
    amplitudes ``(B,)`` mm, in one batched simulation that outputs only those times (plus 0)."""
    d = scene.design
    batch_scene = with_actuation(scene.replace(design=Design(corners, d.n_cols, d.n_rows)), float(frequency_hz), amplitude_mm)
    times = sample_times(torch.tensor(float(frequency_hz), dtype=torch.float64), n_points, n_periods)[-2 * n_points:]
    t_out = times if float(times[0]) == 0.0 else torch.cat([times.new_zeros(1), times])  # the run starts at rest at t = 0
    traj = simulate(batch_scene, float(times[-1]), saveat=SaveAt(t_out=t_out), solver=Solver(solver, dt=dt), checks=Checks(energy=False),
                    compile=compile, dtype=dtype)
    return traj.q[:, -2 * n_points :, scene.endeffector, :2].to(torch.float64).reshape(-1, 2, n_points, 2)


def _simulate_robust(scene: Scene, sb: SampleBatch, exp: Experiment, dt: float, compile: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Simulate a batch, one batched simulation per drive frequency; if one fails, each of its
    samples alone (failed samples: NaN, valid False)."""
    d = exp.data
    dt_type = DTYPES[d.dtype]
    corners = torch.as_tensor(sb.corners, dtype=torch.float64)
    amps = torch.as_tensor(sb.amplitude_mm, dtype=torch.float64)
    out = np.full((len(amps), 2, d.n_points, 2), np.nan)
    valid = np.zeros(len(amps), bool)
    with torch.no_grad():
        for f in np.unique(sb.frequency_hz):
            idx = np.flatnonzero(sb.frequency_hz == f)
            try:
                out[idx] = simulate_batch(scene, corners[idx], float(f), amps[idx], d.n_points, d.n_periods, dt, compile=compile, dtype=dt_type).numpy()
                valid[idx] = True
                continue
            except SimulationError:
                pass
            for i in idx:
                try:
                    out[i] = simulate_batch(scene, corners[i : i + 1], float(f), amps[i : i + 1], d.n_points, d.n_periods, dt, dtype=dt_type)[0].numpy()
                    valid[i] = True
                except SimulationError:
                    pass
    return out, valid


def summarise(last_two: np.ndarray, targets: torch.Tensor) -> dict[str, np.ndarray]:
    """Cost-relevant scalars of ``(B, 2, n, 2)`` mm phase samples against targets ``(C, n, 2)``:
    periodicity (mm RMS between the periods), signed area (mm^2), size (mm RMS radius), costs
    ``(B, C)`` mm."""
    last = torch.as_tensor(last_two[:, 1])
    prev = torch.as_tensor(last_two[:, 0])
    centred = last - last.mean(-2, keepdim=True)
    return {
        "trajectory": last.numpy(),
        "previous": prev.numpy(),
        "periodicity_mm": (last - prev).pow(2).sum(-1).mean(-1).sqrt().numpy(),
        "signed_area_mm2": signed_area(last).numpy(),
        "size_mm": centred.pow(2).sum(-1).mean(-1).sqrt().numpy(),
        "costs_mm": l2_cost(last[:, None], targets[None].to(last)).numpy(),
    }


# ---------------------------------------------------------------------------- shards
def parse_shard(spec: str | None) -> tuple[int, int]:
    """``"i/N"`` -> ``(i, N)`` with ``0 <= i < N`` (None: the whole dataset, ``(0, 1)``)."""
    if spec is None:
        return 0, 1
    try:
        i, n = (int(v) for v in str(spec).split("/"))
    except ValueError:
        raise ConfigError(f"--shard must look like i/N (e.g. 0/4), got {spec!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise ConfigError(f"--shard {spec}: need 0 <= i < N")
    return i, n


def _shard_dir(root: Path, i: int, n: int) -> Path:
    return root / f"shard-{i:03d}-of-{n:03d}"


def _batch_name(k: int) -> str:
    return f"batch-{k:06d}.npz"


def _manifest(exp: Experiment, dt: float) -> dict:
    d = exp.data
    return {
        "format": FORMAT_VERSION,
        "config_hash": config_hash(exp),
        "seed": d.seed,
        "n_samples": d.n_samples,
        "batch_size": d.batch_size,
        "n_batches": d.n_batches,
        "grid": [exp.reference.n_cols, exp.reference.n_rows],
        "n_points": d.n_points,
        "n_periods": d.n_periods,
        "ranges": {"frequency_hz": list(d.frequency_hz), "amplitude_mm": list(d.amplitude_mm), "angles_deg": list(d.angles_deg),
                   "max_perturbation_mm": d.max_perturbation_mm},
        "dataset": d.to_dict(),
        "scene_config": portable_scene_cfg(exp.scene_cfg),
        "simulator_version": simulator_version(),
        "solver": "verlet",
        "dt_s": dt,
        "target_names": [f"condition_{c}" for c in range(len(conditions_from_config(exp.scene_cfg)))],
        "samples_per_design": len(exp.scene_cfg["conditions"]) if d.drive == "conditions" else 1,
    }


def _check_manifest(found: dict, expected: dict, root: Path) -> None:
    for key in ("format", "config_hash", "simulator_version", "dt_s"):
        if found.get(key) != expected[key]:
            raise DatasetError(
                f"{root / MANIFEST}: {key} is {found.get(key)!r} but this config/simulator gives {expected[key]!r};"
                " the folder holds another dataset (use a new folder, or --force to replace it)"
            )


def generate(exp: Experiment, root: str | Path, shard: tuple[int, int] = (0, 1), progress: bool = True, log=print, compile: bool = False,
             cluster: ClusterSpec | None = None) -> dict:
    """Simulate every batch of shard ``shard = (i, N)`` that is not yet on disk (resumable).

    On a ``cluster`` (:mod:`metarobo.cluster`) each batch is one task, and this process writes each
    batch file as its task returns: a stopped run keeps the batches written, a task whose worker
    died is rerun by Ray, and the samples do not depend on where or in which order batches ran.

    ``compile`` evaluates forces through ``torch.compile`` (same physics, faster per step after a
    one-off compile; it does not enter the config hash).
    A present batch file is validated and skipped; a corrupt one stops the run with a
    :class:`DatasetError`. Returns ``{"simulated": n_batches, "skipped": n, "samples": n, "wall_s": s}``.
    """
    from tqdm import tqdm

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    i, n = shard
    dt = dataset_step(exp)
    expected = _manifest(exp, dt)
    man_path = root / MANIFEST
    if man_path.exists():
        _check_manifest(_read_manifest(root), expected, root)
    else:
        write_json(man_path, expected)
    out = _shard_dir(root, i, n)
    out.mkdir(exist_ok=True)
    d = exp.data
    mine = list(range(i, d.n_batches, n))
    todo = [k for k in mine if not (out / _batch_name(k)).exists()]
    for k in set(mine) - set(todo):
        _load_batch(out / _batch_name(k), expected, k)
    targets = torch.stack([c.target.points for c in conditions_from_config(exp.scene_cfg)])
    history = history_designs(d.history, exp.scene_cfg) if d.history else None
    start = time.perf_counter()
    bar = tqdm(total=len(mine), initial=len(mine) - len(todo), desc=f"shard {i}/{n}", unit="batch", disable=not progress, dynamic_ncols=True)
    with session(cluster) as runner:  # on a cluster, each batch is a task; its file is written here as it arrives
        for _, (k, arrays, wall_s) in runner.map(simulate_dataset_batch, _BatchJob(exp, dt, targets, history, compile), todo):
            _write_batch(out / _batch_name(k), arrays, expected["config_hash"], k)
            bar.update(1)
            fs = ", ".join(f"{f:.3f}" for f in np.unique(arrays["frequency_hz"]))
            log(f"batch {k}: {len(arrays['valid'])} samples at {fs} Hz, {int(arrays['valid'].sum())} valid, {wall_s:.1f} s")
    bar.close()
    return {"simulated": len(todo), "skipped": len(mine) - len(todo), "samples": sum(d.batch_samples(k) for k in mine), "wall_s": time.perf_counter() - start}


@dataclass(frozen=True)
class _BatchJob:
    """What every batch of a dataset shares: the experiment, the step (s), the targets ``(C, n, 2)``
    mm, the history designs (or None) and whether to compile."""

    exp: Experiment
    dt: float
    targets: torch.Tensor
    history: np.ndarray | None
    compile: bool


def simulate_dataset_batch(job: _BatchJob, k: int) -> tuple[int, dict[str, np.ndarray], float]:
    """Draw and simulate batch ``k`` (one task of :func:`generate`): ``(k, its arrays, wall time s)``."""
    t0 = time.perf_counter()
    sb = sample_batch(job.exp, k, job.history)
    extra: dict[str, np.ndarray] = {}
    if job.exp.data.quantity == "walker_velocity":
        res = velocity_batch(walker_problem(job.exp, job.dt), torch.as_tensor(sb.corners), torch.as_tensor(sb.frequency_hz),
                             torch.as_tensor(sb.amplitude_mm))
        last_two, valid = res["foot_mm"], res["valid"]
        extra = {key: res[key] for key in WALKER_ARRAYS}
    else:
        last_two, valid = _simulate_robust(job.exp.scene, sb, job.exp, job.dt, job.compile)
    arrays = {**extra, "corners": sb.corners.astype(np.float32), "frequency_hz": sb.frequency_hz, "amplitude_mm": sb.amplitude_mm,
              "angle_deg": sb.angle_deg, "scale_mm": sb.scale_mm, "source": sb.source, "valid": valid, **summarise(last_two, job.targets)}
    if job.exp.data.hinge_ratios is not None or job.exp.data.spacings_mm is not None:  # the family; absent in datasets of one ratio and spacing
        arrays.update(hinge_ratio=sb.hinge_ratio, spacing_mm=sb.spacing_mm)
    return k, arrays, time.perf_counter() - t0


def _write_batch(path: Path, arrays: dict, chash: str, k: int) -> None:
    write_npz(path, {"config_hash": np.array(chash), "batch_index": np.array(k), **arrays})


def _read_manifest(root: Path) -> dict:
    try:
        return json.loads((root / MANIFEST).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{root / MANIFEST} is unreadable ({exc})") from exc


def _load_batch(path: Path, manifest: dict, k: int) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {key: z[key] for key in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise DatasetError(f"corrupt batch file {path} ({type(exc).__name__}: {exc}); delete it and rerun generate to resimulate it") from exc
    walker = manifest.get("dataset", {}).get("quantity") == "walker_velocity"
    missing = [a for a in (*_ARRAYS, *(WALKER_ARRAYS if walker else ()), "config_hash", "batch_index") if a not in data]
    if missing:
        raise DatasetError(f"corrupt batch file {path}: arrays {missing} are missing; delete it and rerun generate")
    if str(data["config_hash"]) != manifest["config_hash"]:
        raise DatasetError(f"mismatched batch file {path}: config hash {data['config_hash']} but the manifest says {manifest['config_hash']}")
    if int(data["batch_index"]) != k:
        raise DatasetError(f"misplaced batch file {path}: it holds batch {int(data['batch_index'])}, not {k}")
    nc, nr = manifest["grid"]
    m = len(data["valid"])
    shapes = {"corners": (m, nc * nr, 4, 2), "trajectory": (m, manifest["n_points"], 2)}
    for key, shape in shapes.items():
        if data[key].shape != shape:
            raise DatasetError(f"mismatched batch file {path}: {key} has shape {data[key].shape}, expected {shape} ({nc} x {nr} grid)")
    if m != min(manifest["batch_size"], manifest["n_samples"] - k * manifest["batch_size"]):
        raise DatasetError(f"corrupt batch file {path}: {m} samples, expected {manifest['batch_size']}")
    return data


def load_dataset(root: str | Path, require_complete: bool = False) -> tuple[dict, dict[str, np.ndarray]]:
    """(manifest, arrays) of every batch under ``root`` in batch order, each array with a leading
    sample axis and ``sample_index``. Every file is checked (see :func:`_load_batch`); a batch found
    in two shard folders is an error; ``require_complete`` also refuses a dataset with missing batches."""
    root = Path(root)
    if not (root / MANIFEST).exists():
        raise DatasetError(f"{root} is not a dataset folder ({MANIFEST} is missing); run 'metarobo surrogate generate' first")
    manifest = _read_manifest(root)
    found: dict[int, Path] = {}
    for p in sorted(root.glob("shard-*/batch-*.npz")):
        k = int(p.stem.split("-")[1])
        if k in found:
            raise DatasetError(f"batch {k} is stored twice ({found[k]} and {p}): shards of different --shard N were mixed")
        if k >= manifest["n_batches"]:
            raise DatasetError(f"{p}: batch {k} is beyond the manifest's {manifest['n_batches']} batches")
        found[k] = p
    if not found:
        raise DatasetError(f"{root} holds no batch files yet")
    missing = sorted(set(range(manifest["n_batches"])) - set(found))
    if missing and require_complete:
        raise DatasetError(f"{root} is incomplete: {len(missing)} of {manifest['n_batches']} batches missing (first {missing[:5]})")
    parts = [(k, _load_batch(found[k], manifest, k)) for k in sorted(found)]
    arrays = {a: np.concatenate([p[a] for _, p in parts]) for a in _ARRAYS}
    arrays["sample_index"] = np.concatenate([k * manifest["batch_size"] + np.arange(len(p["valid"])) for k, p in parts])
    arrays["design_index"] = arrays["sample_index"] // int(manifest.get("samples_per_design", 1))  # a design's drives stay in one split
    for key in (*_FAMILY_ARRAYS, *WALKER_ARRAYS):
        if all(key in p for _, p in parts):
            arrays[key] = np.concatenate([p[key] for _, p in parts])
    return manifest, arrays


#: manifest entries that must agree for datasets to be used together
_COMPATIBLE = ("grid", "n_points", "n_periods", "dt_s", "scene_config")


def _strip(value):
    return {k: v for k, v in value.items() if k not in NOT_SAMPLE_KEYS} if isinstance(value, dict) else value


def load_datasets(roots: list[str | Path] | tuple[str | Path, ...]) -> tuple[list[dict], dict[str, np.ndarray]]:
    """Several dataset folders of the same scene (grid, phase samples, periods, step and scene
    config must agree, else :class:`DatasetError`) as one set of arrays; ``part`` says which folder
    each sample came from (``sample_index`` counts within its folder)."""
    manifests, parts = [], []
    for i, root in enumerate(roots):
        man, arrays = load_dataset(root)
        if manifests:
            for key in _COMPATIBLE:
                if _strip(man[key]) != _strip(manifests[0][key]):
                    raise DatasetError(f"{root} cannot be used with {roots[0]}: their {key} differ")
        manifests.append(man)
        parts.append({**arrays, "part": np.full(len(arrays["valid"]), i)})
    if not parts:
        raise DatasetError("no dataset folder given")
    return manifests, {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if all(k in p for p in parts)}
