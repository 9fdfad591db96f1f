"""Walker policies with stable-baselines3: training (PPO, or SAC) on the batched walker VecEnv, and
evaluation against the best constant (f, A) schedule found by a sweep over the same action range.

Config (experiments/walker_ppo.yaml): ``algorithm`` (ppo | sac), ``seed``, ``total_timesteps``,
``n_envs``, ``env`` (WalkerEnv options), ``hyperparameters`` (passed to the SB3 class; a mapping
keyed by algorithm, ``{ppo: {...}, sac: {...}}``, or one flat mapping),
``policy_kwargs``, ``checkpoint_every_steps``, ``eval_every_steps``, ``n_eval_episodes``,
``baseline_grid`` (points per action axis of the constant-schedule sweep), ``init_policy`` (optional:
a policy folder or .zip, relative to the config file, whose network weights training starts from,
e.g. the ideal-actuator policy fine-tuned on ``actuator: stage``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pickle
import shutil
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from metarobo.errors import ConfigError
from metarobo.outputs import write_json

__all__ = ["ALGORITHMS", "ENV_ID", "LoadedPolicy", "PolicyConfig", "Rollout", "compare_replay", "compare_with_baseline", "constant_sweep", "episode_steps",
           "evaluate_policy_velocity", "format_replay_comparison", "load_policy", "rollout", "train_policy"]

ENV_ID = "metarobo/Walker-v0"
ALGORITHMS = ("ppo", "sac")


@dataclass
class PolicyConfig:
    """Training settings (steps are env steps summed over the parallel envs)."""

    algorithm: str = "ppo"
    seed: int = 0
    total_timesteps: int = 200_000
    n_envs: int = 16
    env: dict = field(default_factory=dict)
    hyperparameters: dict = field(default_factory=dict)
    policy_kwargs: dict = field(default_factory=dict)
    checkpoint_every_steps: int = 50_000
    eval_every_steps: int = 25_000
    n_eval_episodes: int = 16
    baseline_grid: int = 21
    init_policy: str | None = None

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ConfigError(f"algorithm must be one of {ALGORITHMS}, got {self.algorithm!r}")
        for key in ("total_timesteps", "n_envs", "checkpoint_every_steps", "eval_every_steps", "n_eval_episodes"):
            if int(getattr(self, key)) < 1:
                raise ConfigError(f"{key} must be at least 1, got {getattr(self, key)}")
        if self.baseline_grid < 2:
            raise ConfigError(f"baseline_grid must be at least 2, got {self.baseline_grid}")

    @property
    def algorithm_hyperparameters(self) -> dict:
        """The SB3 keyword arguments of this algorithm: ``hyperparameters[algorithm]`` when the
        mapping is keyed by algorithm (ppo/sac), else the mapping itself."""
        hp = dict(self.hyperparameters)
        return dict(hp.get(self.algorithm, {})) if set(hp) & set(ALGORITHMS) else hp

    @classmethod
    def from_dict(cls, data: dict) -> PolicyConfig:
        data = {k: v for k, v in data.items() if not k.startswith("_")}
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"policy config: unknown keys {sorted(unknown)}; known: {sorted(cls.__dataclass_fields__)}")
        return cls(**data)


def sb3_kwargs(hyperparameters: dict) -> dict:
    """SB3 keyword arguments from a config's hyperparameters. ``learning_rate_final`` (optional)
    turns ``learning_rate`` into a linear schedule from its value at the start to this value at
    the end of training (PPO's updates otherwise keep jittering the policy around the optimum)."""
    kw = dict(hyperparameters)
    if "learning_rate_final" in kw:
        start, end = float(kw.get("learning_rate", 3e-4)), float(kw.pop("learning_rate_final"))
        if not (start > 0 and end >= 0):
            raise ConfigError(f"learning_rate must be > 0 and learning_rate_final >= 0, got {start} and {end}")
        kw["learning_rate"] = _LinearSchedule(start, end)
    return kw


@dataclass(frozen=True)
class _LinearSchedule:
    """SB3 schedule: ``end + progress_remaining * (start - end)`` (progress_remaining goes 1 -> 0)."""

    start: float
    end: float

    def __call__(self, progress_remaining: float) -> float:
        return self.end + progress_remaining * (self.start - self.end)


def _algo_class(name: str):
    from stable_baselines3 import PPO, SAC

    return {"ppo": PPO, "sac": SAC}[name]


class _Progress:
    """tqdm progress bar over env steps as an SB3 callback (SB3's own needs the rich package)."""

    def __new__(cls, total: int, enabled: bool):
        from stable_baselines3.common.callbacks import BaseCallback
        from tqdm import tqdm

        class ProgressCallback(BaseCallback):
            def _on_training_start(self) -> None:
                self.bar = tqdm(total=total, desc="train-policy", unit="step", disable=not enabled, dynamic_ncols=True)

            def _on_step(self) -> bool:
                self.bar.update(self.training_env.num_envs)
                return True

            def _on_training_end(self) -> None:
                self.bar.close()

        return ProgressCallback()


def train_policy(cfg: PolicyConfig, out: Path, progress: bool = True) -> dict:
    """Train a policy into ``out`` (prepared by the caller): model.zip, checkpoints/, eval/ (SB3
    EvalCallback logs), progress.csv and TensorBoard events, MODEL_CARD.md, train.json."""
    from stable_baselines3.common.callbacks import (
        CallbackList,
        CheckpointCallback,
        EvalCallback,
    )
    from stable_baselines3.common.logger import configure

    import envs  # noqa: F401  (registers the env id for the model card)
    from envs.vector import WalkerSB3VecEnv

    torch.manual_seed(cfg.seed)
    train_env = WalkerSB3VecEnv(cfg.n_envs, **cfg.env)
    train_env.seed(cfg.seed)
    eval_env = WalkerSB3VecEnv(min(cfg.n_eval_episodes, 16), **cfg.env)
    eval_env.seed(cfg.seed + 10_000)
    algo = _algo_class(cfg.algorithm)
    model = algo("MlpPolicy", train_env, seed=cfg.seed, verbose=0, device="cpu", policy_kwargs=dict(cfg.policy_kwargs) or None,
                 **sb3_kwargs(cfg.algorithm_hyperparameters))
    if cfg.init_policy is not None:
        init = load_policy(cfg.init_policy)
        try:
            model.set_parameters(str(init.path), exact_match=True, device="cpu")
        except (ValueError, KeyError, RuntimeError) as exc:
            raise ConfigError(f"init_policy {init.path} does not fit this config's network ({type(exc).__name__}: {exc})") from exc
    model.set_logger(configure(str(out), ["csv", "tensorboard"]))
    every = lambda steps: max(1, int(steps) // cfg.n_envs)
    callbacks = CallbackList([
        CheckpointCallback(every(cfg.checkpoint_every_steps), str(out / "checkpoints"), name_prefix=f"walker_{cfg.algorithm}"),
        EvalCallback(eval_env, n_eval_episodes=cfg.n_eval_episodes, eval_freq=every(cfg.eval_every_steps), log_path=str(out / "eval"),
                     best_model_save_path=str(out / "eval"), deterministic=True, verbose=0),
        _Progress(cfg.total_timesteps, progress),
    ])
    start = time.perf_counter()
    model.learn(total_timesteps=cfg.total_timesteps, callback=callbacks)
    wall = time.perf_counter() - start
    model.save(out / "model.zip")
    core = train_env.core
    info = {"algorithm": cfg.algorithm, "env_id": ENV_ID, "seed": cfg.seed, "total_timesteps": int(model.num_timesteps), "n_envs": cfg.n_envs,
            "train_wall_s": wall, "env": {**cfg.env, "model": core.model}, "design_hash": core.model_hash,
            "hyperparameters": cfg.algorithm_hyperparameters,
            "policy_kwargs": cfg.policy_kwargs, **({"init_policy": cfg.init_policy} if cfg.init_policy is not None else {})}
    write_json(out / "train.json", info)
    return info


def episode_steps(env_opts: dict) -> int:
    """Control periods per episode of the env options ``env_opts`` (their WalkerSettings fields)."""
    from envs.task import WalkerSettings

    names = {f.name for f in dataclasses.fields(WalkerSettings)}
    return WalkerSettings(**{k: v for k, v in env_opts.items() if k in names}).max_steps


def _episode_velocities(act, n_episodes: int, env_opts: dict, seed: int, bar: tqdm | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run ``n_episodes`` full episodes in parallel (one per sub-env, seeds seed .. seed + n - 1);
    ``act(obs) -> actions`` (n, 2). A walker that falls stays where it fell for the rest of the
    episode. Return the mean forward velocity (mm/s) of each episode over the whole episode time,
    the times (s), the forward body positions (mm) over time, (n_t,) and (n_episodes, n_t), and
    which episodes fell. ``bar`` counts the env steps (n_episodes per control period)."""
    from envs.vector import WalkerCore

    core = WalkerCore(n_episodes, **env_opts)
    core.reset(np.arange(n_episodes), [seed + i for i in range(n_episodes)])
    steps = core.settings.max_steps
    obs = core.batch.observe().numpy()
    xs = [np.zeros(n_episodes)]
    fell = np.zeros(n_episodes, dtype=bool)
    for _ in range(steps):
        a = np.asarray(act(obs), dtype=np.float32).reshape(n_episodes, 2)
        obs, _, _, term, _, info = core.step(a)
        # x before the same-step reset; a fallen walker keeps its last position
        xs.append(np.where(fell, xs[-1], core.settings.forward * info["x_mm"]))
        fell |= term
        if bar is not None:
            bar.update(n_episodes)
    x = np.stack(xs, 1)
    t = np.arange(steps + 1) * core.settings.control_period_s
    return x[:, -1] / t[-1], t, x, fell


def evaluate_policy_velocity(model, n_episodes: int, env_opts: dict, seed: int,
                             bar: tqdm | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Deterministic policy rollouts: per-episode mean forward velocity (mm/s), times, positions,
    falls; ``bar`` counts the env steps."""
    return _episode_velocities(lambda obs: model.predict(obs, deterministic=True)[0], n_episodes, env_opts, seed, bar)


#: initial conditions each constant action of the baseline sweep is averaged over
SWEEP_SEEDS = 4


def constant_sweep(grid: int, env_opts: dict, seed: int, n_seeds: int = SWEEP_SEEDS, bar: tqdm | None = None) -> dict:
    """Mean forward velocity of every constant action on a ``grid x grid`` lattice of [-1, 1]^2
    (the env's own rescaling to f and A inside the actuator envelope), averaged over ``n_seeds``
    initial conditions, all in one batch. Returns actions (G, 2), f (Hz), A (mm), velocity (mm/s)
    and whether any of its episodes fell (such a schedule cannot be the baseline); ``bar`` counts
    the env steps."""
    from envs.vector import WalkerCore

    axis = np.linspace(-1.0, 1.0, grid)
    acts = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2).astype(np.float32)
    rows = np.repeat(acts, n_seeds, 0)
    v, _, _, fell = _episode_velocities(lambda obs: rows, rows.shape[0], env_opts, seed, bar)
    core = WalkerCore(1, **env_opts)
    core.batch._actuation(torch.from_numpy(acts))
    return {"actions": acts, "frequency_hz": core.batch.f_hz.numpy().copy(), "amplitude_mm": core.batch.amp_mm.numpy().copy(),
            "velocity_mm_s": v.reshape(-1, n_seeds).mean(1), "fell": fell.reshape(-1, n_seeds).any(1)}


@dataclass
class LoadedPolicy:
    """A saved policy: the SB3 model, its train.json (``{}`` if absent), the env options it was
    trained with and the path of its model.zip."""

    model: object
    train: dict
    env_opts: dict
    path: Path

    @property
    def sha256(self) -> str:
        """SHA-256 of model.zip (hex): names the exact policy in logs."""
        return hashlib.sha256(self.path.read_bytes()).hexdigest()


def load_policy(checkpoint: str | Path) -> LoadedPolicy:
    """Load a policy folder with model.zip (and train.json) or a .zip itself; a missing or
    unreadable file is a :class:`ConfigError` naming it."""
    checkpoint = Path(checkpoint)
    model_path = checkpoint / "model.zip" if checkpoint.is_dir() else checkpoint
    if not model_path.exists():
        raise ConfigError(f"no policy at {model_path} (give a folder with model.zip or the .zip itself)")
    meta_path = model_path.parent / "train.json"
    try:
        train = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    except (UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"{meta_path} is not a readable train.json ({type(exc).__name__}: {exc})") from exc
    env_opts = dict(train.get("env", {}))
    # policies trained before the full model was the default name a gait map instead of a model
    env_opts.setdefault("model", "map" if "gait_map_hash" in train else "full")
    algo = _algo_class(train.get("algorithm", "ppo"))
    try:
        model = algo.load(model_path, device="cpu")
    # SB3 checks a loaded file's parts with assert statements (AssertionError: "No data found in the saved file")
    except (AssertionError, ValueError, KeyError, RuntimeError, EOFError, OSError, zipfile.BadZipFile, pickle.UnpicklingError) as exc:
        raise ConfigError(f"{model_path} is not a readable {algo.__name__} policy ({type(exc).__name__}: {exc})") from exc
    return LoadedPolicy(model, train, env_opts, model_path)


@dataclass
class Rollout:
    """One deterministic episode of a policy on the full model. Per control period k (start
    ``t_s[k]`` s): the action, the commanded frequency (Hz) and amplitude (mm); at every period's
    end ``t_s[k + 1]``: the body's forward position ``x_mm``, height ``y_mm`` (mm, from its settled
    rest) and tilt (rad). The strokes (mm) every 0.1 ms at ``stroke_t_s`` (s): the commanded one and
    the one the strut made (the same with the ideal actuator)."""

    t_s: np.ndarray
    actions: np.ndarray
    frequency_hz: np.ndarray
    amplitude_mm: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    tilt_rad: np.ndarray
    stroke_t_s: np.ndarray
    commanded_mm: np.ndarray
    applied_mm: np.ndarray

    @property
    def velocity_mm_s(self) -> float:
        """Mean forward velocity over the rollout (mm/s), as eval-policy counts it."""
        return float(self.x_mm[-1] / self.t_s[-1])


def rollout(act, env_opts: dict, seed: int, duration_s: float, prescribed: tuple[np.ndarray, np.ndarray] | None = None) -> Rollout:
    """Run ``act(obs) -> action`` (deterministic) for ``duration_s`` s (a whole number of control
    periods) on one full-model walker with ``env_opts``, started as the env starts seed ``seed``.
    ``prescribed`` (t_s in s, stroke in mm): drive the strut with that stroke instead (a log's
    measured stroke; the actuator becomes "stage" for its sampled strut). A walker that falls is a
    :class:`ConfigError` naming the time."""
    from envs.full_model import FullWalkerBatch
    from envs.task import clip_actions
    from envs.vector import WalkerCore
    from metarobo.hardware.stage import StreamedStage

    opts = {**env_opts, "episode_time_s": duration_s, **({"actuator": "stage"} if prescribed is not None else {})}
    if opts.get("model", "full") != "full":
        raise ConfigError(f"a rollout needs the full model (env option model: full), got model {opts['model']!r}")
    core = WalkerCore(1, **opts)
    batch = core.batch
    assert isinstance(batch, FullWalkerBatch)
    if prescribed is not None:
        batch.prescribe(*prescribed)
    T, steps = core.settings.control_period_s, core.settings.max_steps
    if abs(steps * T - duration_s) > 1e-9:
        raise ConfigError(f"duration {duration_s} s is not a whole number of {T} s control periods")
    core.reset(np.arange(1), [seed])
    grid = torch.as_tensor(StreamedStage.grid(T))
    rows: dict[str, list] = {k: [] for k in ("actions", "f", "A", "x", "y", "tilt", "commanded", "applied")}
    obs = batch.observe().numpy()
    for k in range(steps):
        a, _ = clip_actions(np.asarray(act(obs), dtype=np.float32).reshape(1, 2))
        _, _, fell, _ = batch.step(torch.from_numpy(a))
        if bool(fell[0]):
            raise ConfigError(f"the walker fell (or its state diverged) at t = {(k + 1) * T:.2f} s of the rollout (seed {seed})")
        commanded, applied = batch.strokes(grid[:-1] if k < steps - 1 else grid)
        for key, value in (("actions", a[0]), ("f", batch.f_hz[0]), ("A", batch.amp_mm[0]), ("x", core.settings.forward * batch.x[0]),
                           ("y", batch.y[0]), ("tilt", batch.tilt[0]), ("commanded", commanded[0]), ("applied", applied[0])):
            rows[key].append(np.asarray(value, dtype=float))
        obs = batch.observe().numpy()
    cat = lambda key: np.concatenate(rows[key])
    zero = lambda key: np.concatenate([[0.0], np.stack(rows[key])])
    return Rollout(np.arange(steps + 1) * T, np.stack(rows["actions"]), np.stack(rows["f"]), np.stack(rows["A"]), zero("x"), zero("y"),
                   zero("tilt"), np.arange(cat("commanded").size) * float(grid[1]), cat("commanded"), cat("applied"))


def compare_replay(log_path: str | Path, grid: int, progress: bool = False) -> dict:
    """The sim-to-real check of a ``metarobo replay-policy`` log: the walker re-simulated (full
    floor model, the rollout's seed and logged actions) with the log's measured stroke
    (:func:`metarobo.hardware.mcaplog.load_actuation`) and on the stage model
    (``actuator="stage"``: the stroke it predicts for the logged commands, every 0.1 ms), beside
    the policy's simulated velocity and the best constant (f, A) on a ``grid x grid`` lattice of
    actions evaluated the same way (the stage model's stroke, same seed and duration) and on the
    ideal actuator. Velocities in mm/s."""
    from metarobo.hardware.mcaplog import POLICY_ACTION, POLICY_METADATA, load_actuation, read_log

    contents = read_log(log_path)
    if not contents.messages.get(POLICY_METADATA):
        raise ConfigError(f"{log_path} has no {POLICY_METADATA}: log compare needs a `metarobo replay-policy` log")
    meta = contents.messages[POLICY_METADATA][0]
    env_opts, seed, duration = dict(meta["env"]), int(meta["seed"]), float(meta["duration_s"])
    actions = np.array([row["action"] for row in contents.messages.get(POLICY_ACTION, [])], dtype=np.float32)
    if len(actions) < episode_steps({**env_opts, "episode_time_s": duration}):
        raise ConfigError(f"{log_path} holds {len(actions)} policy actions, fewer than its {duration:g} s rollout needs (a log cut short?)")
    t_meas, x_meas = load_actuation(log_path)
    stage_opts = {**env_opts, "actuator": "stage", "episode_time_s": duration}
    logged = iter(actions)
    v_measured = rollout(lambda obs: next(logged), env_opts, seed, duration, prescribed=(t_meas, x_meas)).velocity_mm_s
    logged = iter(actions)
    v_predicted = rollout(lambda obs: next(logged), stage_opts, seed, duration).velocity_mm_s
    with tqdm(total=grid * grid * episode_steps(stage_opts), desc="log compare", unit="env-step", disable=not progress) as bar:
        sweep = constant_sweep(grid, stage_opts, seed, n_seeds=1, bar=bar)
    best = int(np.argmax(np.where(sweep["fell"], -np.inf, sweep["velocity_mm_s"])))
    a_best = sweep["actions"][best]
    ideal_opts = {**stage_opts, "actuator": "ideal"}
    v_ideal, _, _, _ = _episode_velocities(lambda obs: a_best[None], 1, ideal_opts, seed)
    return {
        "log": str(log_path), "checkpoint": meta["checkpoint"], "sha256": meta["sha256"], "seed": seed, "duration_s": duration,
        "actuator": env_opts.get("actuator", "ideal"), "policy_simulated_mm_s": float(meta["velocity_mm_s"]),
        "policy_measured_stroke_mm_s": v_measured, "policy_predicted_stroke_mm_s": v_predicted,
        "retained_fraction": v_measured / float(meta["velocity_mm_s"]),
        "constant_frequency_hz": float(sweep["frequency_hz"][best]), "constant_amplitude_mm": float(sweep["amplitude_mm"][best]),
        "constant_stage_stroke_mm_s": float(sweep["velocity_mm_s"][best]), "constant_ideal_mm_s": float(v_ideal[0]),
        "grid": grid, "measured_samples": int(t_meas.size),
    }


def format_replay_comparison(r: dict) -> str:
    """The table of :func:`compare_replay`'s result."""
    const = f"best constant ({r['constant_frequency_hz']:.2f} Hz, {r['constant_amplitude_mm']:.3f} mm)"
    rows = [
        (f"policy (trained on the {r['actuator']} actuator)", f"simulated, {r['actuator']} actuator", r["policy_simulated_mm_s"]),
        ("policy", f"logged measured stroke ({r['measured_samples']} samples)", r["policy_measured_stroke_mm_s"]),
        ("policy (logged actions)", "stage model's stroke", r["policy_predicted_stroke_mm_s"]),
        (const, "stage model's stroke", r["constant_stage_stroke_mm_s"]),
        (const, "ideal actuator", r["constant_ideal_mm_s"]),
    ]
    lines = [f"{'schedule':<44}{'stroke':<40}{'velocity (mm/s)':>16}"]
    lines += [f"{a:<44}{b:<40}{v:>16.3f}" for a, b, v in rows]
    lines.append(f"{r['log']}: seed {r['seed']}, {r['duration_s']:g} s; the measured stroke keeps {100 * r['retained_fraction']:.1f} % of the"
                 f" simulated velocity; best constant over a {r['grid']} x {r['grid']} action grid (same seed)")
    return "\n".join(lines)


def compare_with_baseline(checkpoint: Path, out: Path, n_episodes: int, grid: int, seed: int, progress: bool = True) -> dict:
    """Evaluate a saved policy and the best constant schedule on the same ``n_episodes`` seeds;
    write result.json, comparison.csv, sweep.npz and position.png into ``out``. ``progress``: a
    tqdm bar (stderr) over the env steps of the policy, the constant sweep and the best constant."""
    from metarobo import plot  # noqa: F401  (house matplotlib style)

    policy = load_policy(checkpoint)
    model, train, env_opts, model_path = policy.model, policy.train, policy.env_opts, policy.path
    total = episode_steps(env_opts) * (2 * n_episodes + grid * grid * SWEEP_SEEDS)
    with tqdm(total=total, desc="eval-policy", unit="env-step", unit_scale=True, disable=not progress, dynamic_ncols=True) as bar:
        v_pol, t, x_pol, pol_fell = evaluate_policy_velocity(model, n_episodes, env_opts, seed, bar)
        sweep = constant_sweep(grid, env_opts, seed, bar=bar)
        best = int(np.argmax(np.where(sweep["fell"], -np.inf, sweep["velocity_mm_s"])))
        a_best = sweep["actions"][best]
        v_base, _, x_base, _ = _episode_velocities(lambda obs: np.repeat(a_best[None], n_episodes, 0), n_episodes, env_opts, seed, bar)
    np.savez(out / "sweep.npz", **sweep)
    _plot_positions(out / "position.png", t, x_pol, x_base, sweep["frequency_hz"][best], sweep["amplitude_mm"][best])
    result = {
        "policy_velocity_mm_s": float(v_pol.mean()), "policy_velocity_std_mm_s": float(v_pol.std()),
        "baseline_velocity_mm_s": float(v_base.mean()), "baseline_velocity_std_mm_s": float(v_base.std()),
        "baseline_frequency_hz": float(sweep["frequency_hz"][best]), "baseline_amplitude_mm": float(sweep["amplitude_mm"][best]),
        "baseline_action": a_best.tolist(), "n_episodes": n_episodes, "seeds": [seed, seed + n_episodes - 1],
        "sweep_points": len(sweep["velocity_mm_s"]), "episode_time_s": float(t[-1]), "checkpoint": str(model_path),
        "policy_beats_baseline": bool(v_pol.mean() >= v_base.mean()), "policy_falls": int(pol_fell.sum()),
        "sweep_points_falling": int(sweep["fell"].sum()), "model": env_opts.get("model", "full"),
        "design_hash": train.get("design_hash", train.get("gait_map_hash")),
    }
    with (out / "comparison.csv").open("w") as fh:
        fh.write("schedule,velocity_mean_mm_s,velocity_std_mm_s,frequency_hz,amplitude_mm\n")
        fh.write(f"policy,{v_pol.mean():.4f},{v_pol.std():.4f},varies,varies\n")
        fh.write(f"best_constant,{v_base.mean():.4f},{v_base.std():.4f},{result['baseline_frequency_hz']:.3f},{result['baseline_amplitude_mm']:.3f}\n")
    write_json(out / "result.json", result)
    return result


def _plot_positions(path: Path, t: np.ndarray, x_pol: np.ndarray, x_base: np.ndarray, f: float, a: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for x, label, colour in ((x_pol, "PPO policy", "C0"), (x_base, f"best constant ({f:.1f} Hz, {a:.2f} mm)", "C1")):
        m, s = x.mean(0), x.std(0)
        ax.plot(t, m, color=colour, label=label)
        ax.fill_between(t, m - s, m + s, color=colour, alpha=0.25)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("forward body position (mm)")
    ax.legend()
    ax.set_title(f"walker on the floor: {x_pol.shape[0]} seeds, mean +- std")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_model_card(out: Path, info: dict, result: dict | None, command: str) -> None:
    """MODEL_CARD.md next to the policy: env, seeds, steps, result and how to reproduce it."""
    lines = [
        f"# walker_{info['algorithm']}: {info['algorithm'].upper()} policy for `{info['env_id']}`", "",
        f"- env: `{info['env_id']}` (envs/walker.py, {_MODEL_NAMES[info['env'].get('model', 'full')]}, design hash `{info.get('design_hash')}`),"
        f" options {info['env']}",
        f"- algorithm: stable-baselines3 {info['algorithm'].upper()}, MlpPolicy, policy_kwargs {info.get('policy_kwargs')},"
        f" hyperparameters {info['hyperparameters']}",
        f"- seed {info['seed']}, {info['total_timesteps']} env steps over {info['n_envs']} parallel envs, {info['train_wall_s']:.0f} s training wall time"
        + (f", starting from the weights of `{info['init_policy']}`" if info.get("init_policy") else ""),
        f"- reproduce: `{command}`", "",
    ]
    if result is not None:
        lines += [
            "## Result (`metarobo eval-policy`, deterministic actions)", "",
            "| schedule | forward velocity (mm/s), mean +- std over seeds |", "|---|---|",
            f"| policy | {result['policy_velocity_mm_s']:.3f} +- {result['policy_velocity_std_mm_s']:.3f} |",
            (f"| best constant ({result['baseline_frequency_hz']:.2f} Hz, {result['baseline_amplitude_mm']:.3f} mm) | "
            f"{result['baseline_velocity_mm_s']:.3f} +- {result['baseline_velocity_std_mm_s']:.3f} |"), "",
            (f"{result['n_episodes']} episodes of {result['episode_time_s']:g} s, seeds {result['seeds'][0]}..{result['seeds'][1]};"
            f" the sweep tried {result['sweep_points']} constant actions."), "",
        ]
    lines += [f"Limits: trained and evaluated in simulation ({_MODEL_NAMES[info['env'].get('model', 'full')]}), not on hardware;"
              " the floor's stiffness and friction are assumed values; see docs/walker.md."]
    (out / "MODEL_CARD.md").write_text("\n".join(lines) + "\n")


_MODEL_NAMES = {"full": "full floor model simulated every control period", "map": "gait-map reduced model of the floor simulation"}


def publish(out: Path, target: Path) -> None:
    """Copy the policy files (model.zip, train.json, MODEL_CARD.md) to ``target`` (e.g. checkpoints/walker_ppo)."""
    target.mkdir(parents=True, exist_ok=True)
    for name in ("model.zip", "train.json", "MODEL_CARD.md"):
        shutil.copy(out / name, target / name)
