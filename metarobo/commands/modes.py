"""``metarobo modes CONFIG``: the lowest natural frequencies of a scene, beside its drive frequency.

A path needs the endeffector to lag the drive: that happens near a resonance. Far below the first
natural frequency the structure follows its drive quasi-statically and every block moves back
and forth along one arc, whatever the geometry."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("modes", help="lowest natural frequencies (Hz) of a scene with its clamps and drives held")
    p.add_argument("config", help="experiment config (YAML/TOML)")
    p.add_argument("-n", "--n-modes", type=int, default=6, help="how many modes (default 6)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def drive_frequencies_hz(scene) -> list[float]:
    """Frequencies (Hz) of the scene's periodic drive and strut signals, in config order."""
    out = []
    for actuator in (*scene.drives, *scene.struts):
        f = getattr(actuator.signal, "frequency_hz", None)
        if f is not None:
            out.append(float(f))
    return out


def run(args: argparse.Namespace) -> int:
    from metarobo.errors import ConfigError
    from metarobo.config_keys import load_checked
    from metarobo.scene import scene_from_config
    from metarobo.system import System

    if args.n_modes < 1:
        raise ConfigError(f"--n-modes must be at least 1, got {args.n_modes}")
    scene = scene_from_config(load_checked(args.config, "experiment"))
    system = System(scene)
    hz = system.natural_frequencies_hz(args.n_modes)[0].tolist()
    drives = drive_frequencies_hz(scene)
    elastic = [f for f in hz if f > 1e-6 * max(hz[-1], 1.0)]
    result = {
        "config": str(args.config),
        "natural_frequencies_hz": hz,
        "n_rigid_body_modes": len(hz) - len(elastic),
        "drive_frequencies_hz": drives,
        "drive_over_first_elastic": [d / elastic[0] for d in drives] if elastic else [],
        "n_blocks": scene.design.n_blocks,
    }
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{args.config}: {scene.design.n_blocks} blocks, lowest natural frequencies (Hz):")
    print("  " + ", ".join(f"{f:.2f}" for f in hz))
    if result["n_rigid_body_modes"]:
        print(
            f"  ({result['n_rigid_body_modes']} modes at 0 Hz: rigid-body motion no clamp holds; a strut's"
            " length and its pinned midpoint are not part of this linearisation)"
        )
    for d, r in zip(drives, result["drive_over_first_elastic"]):
        regime = "quasi-static (the structure follows the drive)" if r < 0.5 else "dynamic"
        print(f"  drive {d:.2f} Hz = {r:.2f} x the first elastic mode: {regime}")
    return 0
