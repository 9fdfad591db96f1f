"""Task files of ``metarobo sweep`` and ``metarobo robustness`` (metarobo/shards.py): a study stopped
after some tasks and resumed with ``--resume`` writes what an uninterrupted one writes and runs only
the missing tasks; nothing the user made is overwritten; ``--force`` moves only the study's folder
aside; a resume with other options, or of a folder that holds no study, is one line. (The same on a
Ray cluster: tests/test_cluster.py.)"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from metarobo import cli
from metarobo.errors import ConfigError
from metarobo.shards import TaskFiles
from tests.test_optimize import tiny_config

SWEEP = ["--n", "3", "--quiet"]
ROBUSTNESS = ["--seeds", "2", "--n-errors", "3", "--max-error", "0.05", "--quiet"]
STUDIES = {"sweep": SWEEP, "robustness": ROBUSTNESS}


@pytest.fixture(scope="module")
def optimized(tmp_path_factory) -> Path:
    """A ``metarobo optimize`` folder of the tiny problem (one evaluation) with both studies run
    uninterrupted in it: the reference."""
    root = tmp_path_factory.mktemp("shards")
    cfg = root / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(tiny_config()))
    out = root / "reference"
    assert cli.main(["optimize", str(cfg), "--out", str(out), "--maxeval", "1", "--quiet"]) == 0
    for verb, opts in STUDIES.items():
        assert cli.main([verb, str(out), *opts]) == 0
    return out


def fresh_run(optimized: Path, dest: Path) -> Path:
    """A copy of the optimize folder without its studies."""
    shutil.copytree(optimized, dest, ignore=shutil.ignore_patterns(*STUDIES))
    return dest


def assert_same_npz(a: Path, b: Path) -> None:
    with np.load(a) as x, np.load(b) as y:
        assert x.files == y.files
        for key in x.files:
            np.testing.assert_array_equal(y[key], x[key], err_msg=f"{b}: {key}")


def stop_after(monkeypatch, n: int) -> list[int]:
    """Make the run stop (as Ctrl-C does) once ``n`` task files are written; returns the written task numbers."""
    written: list[int] = []
    original = TaskFiles.write

    def write(self, k, arrays):
        if len(written) == n:
            raise KeyboardInterrupt
        original(self, k, arrays)
        written.append(k)

    monkeypatch.setattr(TaskFiles, "write", write)
    return written


@pytest.mark.parametrize("verb", list(STUDIES))
def test_a_stopped_study_resumes_to_the_uninterrupted_result(verb, optimized, tmp_path, monkeypatch, capsys):
    run = fresh_run(optimized, tmp_path / "run")
    with monkeypatch.context() as m:
        first = stop_after(m, 2)
        assert cli.main([verb, str(run), *STUDIES[verb]]) == 130  # the interrupt, in one line
    assert first == [0, 1] and sorted(p.name for p in (run / verb / "tasks").glob("task-*")) == ["task-00000.npz", "task-00001.npz"]
    assert "interrupted" in capsys.readouterr().err
    assert cli.main([verb, str(run), *STUDIES[verb]]) == 2  # without --resume the stopped study is not touched
    assert capsys.readouterr().err.strip() == (f"metarobo {verb}: error: {run / verb} holds the task files of an earlier run:"
                                               " --resume continues it (with the same options), --force moves it aside")
    kept = {p.name: p.read_bytes() for p in (run / verb / "tasks").iterdir()}
    with monkeypatch.context() as m:
        second = stop_after(m, 99)
        assert cli.main([verb, str(run), *STUDIES[verb], "--resume"]) == 0
    assert second == [2]  # only the missing task ran
    assert all((run / verb / "tasks" / name).read_bytes() == data for name, data in kept.items())  # the kept ones were not rewritten
    assert_same_npz(optimized / verb / f"{verb}.npz", run / verb / f"{verb}.npz")
    assert sorted(p.name for p in (run / verb).rglob("*")) == sorted(p.name for p in (optimized / verb).rglob("*"))
    assert cli.main([verb, str(run), *STUDIES[verb], "--resume"]) == 0  # a finished study: nothing to run, the same files again
    assert_same_npz(optimized / verb / f"{verb}.npz", run / verb / f"{verb}.npz")


def test_resume_keeps_the_users_files_and_force_moves_only_the_study(optimized, tmp_path):
    run = fresh_run(optimized, tmp_path / "run")
    assert cli.main(["sweep", str(run), *SWEEP]) == 0
    note = run / "sweep" / "notes.txt"
    note.write_text("mine")
    assert cli.main(["sweep", str(run), *SWEEP, "--resume"]) == 0
    assert note.read_text() == "mine"
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    assert cli.main(["sweep", str(run), *SWEEP, "--force"]) == 0
    aside = [p for p in run.iterdir() if p.name.startswith("sweep.old-")]
    assert len(aside) == 1 and (aside[0] / "notes.txt").read_text() == "mine" and not (run / "sweep" / "notes.txt").exists()
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before  # the optimize run's own files untouched
    assert_same_npz(optimized / "sweep" / "sweep.npz", run / "sweep" / "sweep.npz")


def test_resume_refusals_are_one_line(optimized, tmp_path, capsys):
    run = fresh_run(optimized, tmp_path / "run")
    assert cli.main(["sweep", str(run), *SWEEP]) == 0
    assert cli.main(["sweep", str(run), "--n", "5", "--quiet", "--resume"]) == 2
    assert capsys.readouterr().err.strip() == (f"metarobo sweep: error: --resume: {run / 'sweep'} was begun with n = 3, this run has 5;"
                                               " rerun with the same options and inputs, or use --force to move it aside")
    (run / "robustness").mkdir()
    (run / "robustness" / "mine.txt").write_text("x")
    assert cli.main(["robustness", str(run), *ROBUSTNESS, "--resume"]) == 2
    assert "holds no task files of an earlier run" in capsys.readouterr().err
    assert (run / "robustness" / "mine.txt").read_text() == "x"
    with pytest.raises(SystemExit):
        cli.main(["sweep", str(run), *SWEEP, "--resume", "--force"])
    assert "not allowed with argument" in capsys.readouterr().err.splitlines()[-1]


def test_a_foreign_task_file_is_refused(tmp_path):
    a = TaskFiles.open(tmp_path / "a", {"study": "sweep", "n": 3})
    a.write(0, {"x": np.zeros(2)})
    b = TaskFiles.open(tmp_path / "b", {"study": "sweep", "n": 4})
    shutil.copy(a.path(0), b.path(0))
    with pytest.raises(ConfigError, match="belongs to another study or task"):
        b.load(0)
    a.path(1).write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="corrupt task file"):
        a.load(1)
    np.testing.assert_array_equal(TaskFiles.open(tmp_path / "a", {"study": "sweep", "n": 3}, resume=True).load(0)["x"], np.zeros(2))


def test_a_study_that_fails_before_its_first_task_leaves_nothing(optimized, tmp_path):
    run = fresh_run(optimized, tmp_path / "run")
    assert cli.main(["robustness", str(run), "--seeds", "0", "--quiet"]) == 2
    assert not (run / "robustness").exists()
