"""What metarobo promises (README "What metarobo promises"): what is refused, what --force touches,
what is kept after a crash, one clear line instead of a traceback, and the fixes of issue 18."""

from __future__ import annotations

import argparse
import json
import math
import shutil
import signal
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
import yaml
from test_cli import CONFIG  # 3 x 2 scene, raised-cosine drive at 40 Hz, one period

import envs
from envs.walker import WalkerSettings
from metarobo.cli import build_parser, main
from metarobo.errors import ConfigError, SimulationError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def config(tmp_path) -> Path:
    path = tmp_path / "scene.yaml"
    path.write_text(CONFIG)
    return path


def one_line_error(capsys, *words: str) -> str:
    """The verb's stderr: one line (no traceback) holding every one of ``words``."""
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


def simulate(config: Path, out: Path, *extra: str) -> int:
    return main(["simulate", str(config), "--out", str(out), "--no-animation", *extra])


# ---------------------------------------------------------------------------- 2: MCAP logs
def test_log_inspect_refuses_what_is_not_mcap(tmp_path, capsys):
    assert main(["log", "inspect", str(ROOT / "README.md")]) == 2
    one_line_error(capsys, "README.md is not an MCAP log")
    assert main(["log", "inspect", str(tmp_path)]) == 2
    one_line_error(capsys, "is not a file")
    (tmp_path / "empty.mcap").write_bytes(b"")
    assert main(["log", "inspect", str(tmp_path / "empty.mcap")]) == 2
    one_line_error(capsys, "is empty")


def test_load_actuation_refuses_random_bytes(tmp_path):
    from metarobo.hardware import load_actuation

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ConfigError, match="not an MCAP log"):
        load_actuation(junk)
