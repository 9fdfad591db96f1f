"""``metarobo replay-policy CHECKPOINT --port PORT | --dry-run --log run.mcap``: a trained walker
policy on the Xeryon stage (docs/hardware.md, "Replaying a policy").

The policy is rolled out on its env (deterministic actions, ``--seed``), for ``--duration`` s; its
commanded stroke (the env's :class:`metarobo.signals.StageStroke` segments, one per control
period) is checked against the stage's limits segment by segment before the port is opened, then
streamed as DPOS setpoints one tick ahead at 200 Hz (:class:`metarobo.hardware.stage.StreamedStage`
simulates the same). The MCAP log holds the whole experiment: the stage's topics, plus the policy
(checkpoint SHA-256, env id and version, options, seed), its actions, the stroke its simulated
walker saw, the stage model's predicted response and the simulated body motion
(:data:`metarobo.hardware.mcaplog.POLICY_TOPICS`). ``metarobo log compare`` closes the loop.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

from metarobo.commands.replay import add_stage_arguments, replay_reporting
from metarobo.errors import ConfigError
from metarobo.hardware.limits import XLA_5_55_1250
from metarobo.hardware.mcaplog import (
    POLICY_ACTION,
    POLICY_METADATA,
    POLICY_TOPICS,
    SIM_BODY,
    SIM_STAGE,
    SIM_STROKE,
    RunLog,
    format_summary,
    refuse_existing,
)
from metarobo.hardware.replay import Schedule
from metarobo.hardware.stage import STREAM_RATE_HZ, StageDynamics, StreamedStage

#: s, spacing of the logged strokes (the rollout has them every 0.1 ms)
LOG_STROKE_STEP_S = 1e-3
#: first seed of eval-policy's episodes: the default rollout is its first episode
DEFAULT_SEED = 1000


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``replay-policy`` verb."""
    p = subparsers.add_parser(
        "replay-policy",
        help="replay a trained walker policy on the Xeryon stage (or the emulator with --dry-run)",
        description="Roll a policy out on its env (deterministic, seeded), check its stroke against the stage's limits "
        "before the port is opened, stream it to the stage and log everything to MCAP (stage, policy, simulated walker). "
        "The stage is sent STOP on every exit.",
    )
    p.add_argument("checkpoint", help="policy folder with model.zip and train.json (e.g. checkpoints/walker_ppo) or a .zip")
    add_stage_arguments(p)
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help="env seed of the rollout (default %(default)s: eval-policy's first)")
    p.add_argument("--duration", type=float, help="seconds to roll out and replay (default the env's episode_time_s)")
    p.add_argument("--moving-mass-g", type=float, help="the stage's moving mass in g (default the env's moving_mass_g)")
    p.add_argument("--poll-ms", type=int, default=5, help="encoder stream period of the controller in ms (default %(default)s)")
    p.add_argument("--settings", help="Xeryon settings file to send after enabling the stage")
    p.add_argument("--latency-ms", type=float, default=1.0, help="emulator one-way latency with --dry-run (ms)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Roll out, check, replay, print the log summary. Exit 1 when the stage or its link failed."""
    import gymnasium

    import envs
    from envs.task import WalkerSettings
    from training.policy import ENV_ID, load_policy, rollout

    if args.dry_run == bool(args.port):
        which = "both --port and --dry-run were given" if args.dry_run else "neither --port nor --dry-run was given"
        raise ConfigError(f"{which}: give --port PORT (the controller's serial device) or --dry-run (the emulator)")
    if args.poll_ms < 1:
        raise ConfigError(f"--poll-ms must be at least 1 ms, got {args.poll_ms}")
    refuse_existing(args.log, args.force)  # before the rollout's seconds, not after
    policy = load_policy(args.checkpoint)
    names = set(WalkerSettings.__dataclass_fields__)
    settings = WalkerSettings(**{k: v for k, v in policy.env_opts.items() if k in names})
    duration = settings.episode_time_s if args.duration is None else args.duration
    steps = round(duration / settings.control_period_s)
    if not (math.isfinite(duration) and steps >= 1 and abs(steps * settings.control_period_s - duration) < 1e-9):
        raise ConfigError(f"--duration must be a positive whole number of {settings.control_period_s:g} s control periods, got {duration}")
    mass = settings.moving_mass_g if args.moving_mass_g is None else args.moving_mass_g
    roll = rollout(lambda obs: policy.model.predict(obs, deterministic=True)[0], policy.env_opts, args.seed, duration)
    XLA_5_55_1250.check_strokes(roll.t_s[:-1], roll.frequency_hz, roll.amplitude_mm, mass)

    stage = StreamedStage(1, StageDynamics(XLA_5_55_1250, mass))
    t_sig = np.append(stage.ticks(duration), duration)  # what the stream sends: the stroke at the ticks
    x_sig = np.interp(t_sig, roll.stroke_t_s, roll.commanded_mm)
    predicted = stage.follow(x_sig[None, 1:], duration)[0]  # one tick ahead, as drive() streams
    every = round(LOG_STROKE_STEP_S / (roll.stroke_t_s[1] - roll.stroke_t_s[0]))
    design = policy.train.get("design_hash")
    meta: dict[str, Any] = {
        "checkpoint": str(policy.path), "sha256": policy.sha256, "env_id": ENV_ID, "env_version": gymnasium.spec(envs.WALKER_ID).version,
        "env": policy.env_opts, "seed": args.seed, "design_hash": design, "duration_s": duration, "velocity_mm_s": roll.velocity_mm_s,
    }

    def log_rollout(log: RunLog, t0: float) -> None:
        log.write(POLICY_METADATA, t0, **meta)
        for t, a, f, amp in zip(roll.t_s, roll.actions, roll.frequency_hz, roll.amplitude_mm):
            log.write(POLICY_ACTION, t0 + t, action=a.tolist(), frequency_hz=f, amplitude_mm=amp)
        for t, x, y, tilt in zip(roll.t_s, roll.x_mm, roll.y_mm, roll.tilt_rad):
            log.write(SIM_BODY, t0 + t, x_mm=x, y_mm=y, tilt_rad=tilt)
        for t, x in zip(roll.stroke_t_s[::every], roll.applied_mm[::every]):
            log.write(SIM_STROKE, t0 + t, position_mm=x)
        for t, x in zip(stage.grid(duration)[::every], predicted[::every]):
            log.write(SIM_STAGE, t0 + t, position_mm=x)

    schedule = Schedule.from_signal(t_sig, x_sig, mass, design=design, stream_speed_mm_s=stage.speed_mm_s)
    options = {"policy": meta, "rate_hz": STREAM_RATE_HZ, "stream": True, "dry_run": args.dry_run, "poll_ms": args.poll_ms}
    summary = replay_reporting(args, schedule, options, rate_hz=STREAM_RATE_HZ, stream=True, poll_ms=args.poll_ms,
                               topics=POLICY_TOPICS, on_stopped=log_rollout)
    if summary is None:
        return 1
    print(format_summary(summary))
    print(f"policy {policy.path} (sha256 {policy.sha256[:12]}), seed {args.seed}: simulated forward velocity {roll.velocity_mm_s:.3f} mm/s"
          f" over {duration:g} s (actuator {settings.actuator}); compare with the logged stroke: metarobo log compare {args.log}")
    return 0
