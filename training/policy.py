"""Walker policies with stable-baselines3: training (PPO, or SAC) on the batched walker VecEnv, and
evaluation against the best constant (f, A) schedule found by a sweep over the same action range.

Config (experiments/walker_ppo.yaml): ``algorithm`` (ppo | sac), ``seed``, ``total_timesteps``,
``n_envs``, ``env`` (WalkerEnv options), ``hyperparameters`` (passed to the SB3 class; a mapping
keyed by algorithm, ``{ppo: {...}, sac: {...}}``, or one flat mapping),
``policy_kwargs``, ``checkpoint_every_steps``, ``eval_every_steps``, ``n_eval_episodes``,
``baseline_grid`` (points per action axis of the constant-schedule sweep).
"""

from __future__ import annotations

import dataclasses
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

__all__ = ["ALGORITHMS", "ENV_ID", "PolicyConfig", "compare_with_baseline", "constant_sweep", "episode_steps", "evaluate_policy_velocity", "train_policy"]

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
            "policy_kwargs": cfg.policy_kwargs}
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


def compare_with_baseline(checkpoint: Path, out: Path, n_episodes: int, grid: int, seed: int, progress: bool = True) -> dict:
    """Evaluate a saved policy and the best constant schedule on the same ``n_episodes`` seeds;
    write result.json, comparison.csv, sweep.npz and position.png into ``out``. ``progress``: a
    tqdm bar (stderr) over the env steps of the policy, the constant sweep and the best constant."""
    from metarobo import plot  # noqa: F401  (house matplotlib style)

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
        f"- seed {info['seed']}, {info['total_timesteps']} env steps over {info['n_envs']} parallel envs, {info['train_wall_s']:.0f} s training wall time",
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
