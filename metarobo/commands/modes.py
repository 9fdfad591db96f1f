"""``metarobo modes CONFIG``: the lowest natural frequencies of a scene, beside its drive frequency.

A path needs the endeffector to lag the drive: that happens near a resonance. Far below the first
natural frequency the structure follows its drive quasi-statically and every block moves back
and forth along one arc, whatever the geometry."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("modes", help="lowest natural frequencies (Hz) of a scene with its clamps and drives held, and their damping ratios")
    p.add_argument("config", help="experiment config (YAML/TOML)")
    p.add_argument("-n", "--n-modes", type=int, default=6, help="how many modes (default 6)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from metarobo.config import load_checked
    from metarobo.errors import ConfigError
    from metarobo.scene import scene_from_config
    from metarobo.studies import modes_summary

    if args.n_modes < 1:
        raise ConfigError(f"--n-modes must be at least 1, got {args.n_modes}")
    scene = scene_from_config(load_checked(args.config, "experiment"))
    result = {"config": str(args.config), **modes_summary(scene, args.n_modes)}
    hz, drives = result["natural_frequencies_hz"], result["drive_frequencies_hz"]
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{args.config}: {scene.design.n_blocks} blocks, lowest natural frequencies (Hz):")
    print("  " + ", ".join(f"{f:.2f}" for f in hz))
    if result["modal_damping_ratios"] is not None:
        print("  modal damping ratios: " + ", ".join("-" if z is None else f"{100 * z:.2f} %" for z in result["modal_damping_ratios"]))
    if result["n_rigid_body_modes"]:
        print(
            f"  ({result['n_rigid_body_modes']} modes at 0 Hz: rigid-body motion no clamp holds; a strut's"
            " length and its pinned midpoint are not part of this linearisation)"
        )
    for d, r in zip(drives, result["drive_over_first_elastic"]):
        regime = "quasi-static (the structure follows the drive)" if r < 0.5 else "dynamic"
        print(f"  drive {d:.2f} Hz = {r:.2f} x the first elastic mode: {regime}")
    return 0
