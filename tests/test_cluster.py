"""``--cluster``: the studies and the surrogate dataset on a local Ray cluster of 2 workers that
these tests start (``local:2``, through :func:`metarobo.cluster.session`) and stop, against the
single-process runs; a worker killed in the middle of ``surrogate generate``; a stopped driver
resumed; bad ``--cluster`` values."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from test_surrogate import write_configs

from metarobo import cli
from metarobo.cluster import ClusterSpec, parse_cluster, session
from metarobo.errors import ClusterError, ConfigError
from metarobo.optimize import problem_from_config
from metarobo.studies import fa_sweep, robustness
from tests.test_optimize import tiny_config
from training.dataset import generate, load_dataset, load_experiment

ROOT = Path(__file__).resolve().parents[1]
LOCAL2 = ClusterSpec("local", num_cpus=2)
#: 8 batches of 2 samples: enough tasks that some are in flight when one worker is killed
DATA = {"n_samples": 16, "batch_size": 2, "seed": 5, "frequency_hz": [190.0, 250.0], "amplitude_mm": [0.15, 0.25], "angles_deg": [14.0, 15.0],
        "max_perturbation_mm": 0.1, "n_periods": 2, "n_points": 8, "dtype": "float64"}


# ---------------------------------------------------------------------------- without Ray
@pytest.mark.parametrize("spec, parsed", [("local:2", ClusterSpec("local", num_cpus=2)), ("auto", ClusterSpec("auto", address="auto")),
                                          ("ray://10.0.0.5:10001", ClusterSpec("client", address="ray://10.0.0.5:10001"))])
def test_parse_cluster(spec, parsed, monkeypatch):
    monkeypatch.setattr("importlib.util.find_spec", lambda name: object())  # as if Ray were installed
    assert parse_cluster(spec) == parsed
    assert str(parsed) == spec


@pytest.mark.parametrize("spec", ["local:0", "local", "local:x", "ray://host", "ray://host:0", "http://h:1", "", "4"])
def test_bad_cluster_values_are_one_line(spec, capsys):
    with pytest.raises(ConfigError, match="is not a cluster: use local:N"):
        parse_cluster(spec)
    with pytest.raises(SystemExit) as exit_:
        cli.main(["sweep", "some_run", "--cluster", spec])
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2 and "Traceback" not in err
    assert err.splitlines()[-1] == (f"metarobo sweep: error: argument --cluster: {spec!r} is not a cluster:"
                                    " use local:N (N >= 1 workers), auto or ray://HOST:PORT")


def test_without_ray_the_option_names_the_extra(monkeypatch, capsys):
    monkeypatch.setattr("importlib.util.find_spec", lambda name: None)
    with pytest.raises(ClusterError, match=r'pip install -e "\.\[cluster\]"'):
        parse_cluster("local:2")
    with pytest.raises(SystemExit):
        cli.main(["surrogate", "generate", "cfg.yaml", "--out", "x", "--cluster", "local:2"])
    assert capsys.readouterr().err.splitlines()[-1] == ('metarobo surrogate generate: error: argument --cluster:'
                                                        ' local:2 needs Ray, which is not installed: pip install -e ".[cluster]"')


def test_the_library_and_the_verbs_do_not_import_ray():
    code = "import sys, metarobo.cluster, metarobo.studies, metarobo.cli, training.dataset; metarobo.cli.build_parser(); assert 'ray' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})


# ---------------------------------------------------------------------------- on a local cluster
@pytest.fixture(scope="module")
def ray_cluster():
    """A local Ray cluster of 2 CPUs, started by ``session(local:2)`` and stopped at the end; the
    library's sessions inside reuse this connection."""
    ray = pytest.importorskip("ray", reason='Ray is not installed (pip install -e ".[cluster]"; .ci/run installs it)')
    with session(LOCAL2):
        assert ray.is_initialized() and ray.cluster_resources()["CPU"] == 2
        yield ray
    assert not ray.is_initialized()


@pytest.fixture(scope="module")
def problem():
    return problem_from_config(tiny_config())


def test_sweep_on_the_cluster_equals_one_batch(ray_cluster, problem):
    kw = {**problem.sim.evaluation_args(None), "n_periods": 2}
    tgt = problem.conditions[0].target
    one = fa_sweep(problem.scene, tgt, 80.0, 2.0, n=5, step=0.3, **kw)
    rows = fa_sweep(problem.scene, tgt, 80.0, 2.0, n=5, step=0.3, cluster=LOCAL2, **kw)
    assert np.isfinite(one.costs_mm).sum() >= 20
    for name in ("costs_mm", "paths_mm", "periodicity"):
        np.testing.assert_allclose(getattr(rows, name), getattr(one, name), rtol=1e-9, atol=1e-12, equal_nan=True, err_msg=name)


def test_robustness_on_the_cluster_equals_one_process(ray_cluster, problem):
    kw = {**problem.sim.evaluation_args(None), "n_periods": 2}
    args = (problem.scene, problem.conditions[0].target, 80.0, 2.0, [0.0, 0.02, 0.05, 3.0])
    one = robustness(*args, n_seeds=3, seed=7, **kw)
    many = robustness(*args, n_seeds=3, seed=7, cluster=LOCAL2, **kw)
    assert one.n_invalid == many.n_invalid and one.n_invalid[-1] == 3
    assert one.stats()[2]["std_cost_mm"] > 0  # the seeds differ within a factor
    for a, b in zip(one.costs_mm, many.costs_mm):
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
    for a, b in zip(one.example_corners, many.example_corners):
        assert (a is None and b is None) or np.array_equal(a, b)


def test_cli_sweep_and_robustness_write_the_same_files(ray_cluster, tmp_path):
    import yaml

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(tiny_config()))
    assert cli.main(["optimize", str(cfg), "--out", str(tmp_path / "one"), "--maxeval", "1", "--quiet"]) == 0
    shutil.copytree(tmp_path / "one", tmp_path / "cluster")
    runs = {}
    for name in ("one", "cluster"):
        out = tmp_path / name
        extra = ["--cluster", "local:2"] if name == "cluster" else []
        assert cli.main(["sweep", str(out), "--n", "3", *extra]) == 0
        assert cli.main(["robustness", str(out), "--seeds", "2", "--n-errors", "3", "--max-error", "0.05", *extra]) == 0
        runs[name] = out
    for rel in ("sweep/sweep.npz", "robustness/robustness.npz"):
        with np.load(runs["one"] / rel) as a, np.load(runs["cluster"] / rel) as b:
            assert a.files == b.files
            for key in a.files:
                np.testing.assert_allclose(b[key], a[key], rtol=1e-9, atol=1e-12, equal_nan=True, err_msg=f"{rel}: {key}")
    assert sorted(p.name for p in (runs["one"] / "sweep").iterdir()) == sorted(p.name for p in (runs["cluster"] / "sweep").iterdir())


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    root = tmp_path_factory.mktemp("cluster_data")
    exp = load_experiment(write_configs(root / "cfg", data=DATA))
    reference = root / "single"
    generate(exp, reference, progress=False, log=lambda m: None)
    return exp, load_dataset(reference, require_complete=True)[1], root


def _same_dataset(folder: Path, reference: dict) -> None:
    files = sorted(p.name for p in folder.rglob("batch-*"))
    assert files == [f"batch-{k:06d}.npz" for k in range(8)]  # every batch once, no temporary file left
    _, arrays = load_dataset(folder, require_complete=True)
    for key, ref in reference.items():
        if ref.dtype.kind == "f":
            np.testing.assert_allclose(arrays[key], ref, rtol=1e-9, atol=1e-12, equal_nan=True, err_msg=key)
        else:
            assert np.array_equal(arrays[key], ref), key


def _task_workers() -> list[int]:
    """Process ids of the Ray workers running a dataset batch now (Ray titles a busy worker ``ray::<task>``)."""
    out = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and (proc / "cmdline").read_bytes().startswith(b"ray::simulate_dataset_batch"):
                out.append(int(proc.name))
        except OSError:
            pass
    return out


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the worker to kill in /proc (Linux)")
def test_a_killed_worker_loses_and_duplicates_no_batch(ray_cluster, experiment):
    exp, reference, root = experiment
    out = root / "killed"
    killed: list[int] = []

    def kill_one_worker() -> None:  # once the first batch is written, kill a worker in the middle of its task
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            if any(out.rglob("batch-*.npz")) and (busy := _task_workers()):
                os.kill(busy[0], signal.SIGKILL)
                killed.append(busy[0])
            time.sleep(0.01)

    killer = threading.Thread(target=kill_one_worker)
    killer.start()
    try:
        res = generate(exp, out, progress=False, log=lambda m: None, cluster=LOCAL2)
    finally:
        killed.append(0)  # stops the killer if it found nothing
        killer.join()
    assert killed[0] != 0, "no worker was busy with a batch after the first one was written"
    assert res["simulated"] == 8
    _same_dataset(out, reference)


def test_a_stopped_driver_resumes_the_rest(ray_cluster, experiment, capsys):
    exp, reference, root = experiment
    out = root / "stopped"

    class Stop(Exception):
        pass

    def stop_after_two(msg: str, seen: list = []) -> None:  # noqa: B006  (counts the calls)
        seen.append(msg)
        if len(seen) == 2:
            raise Stop

    with pytest.raises(Stop):
        generate(exp, out, progress=False, log=stop_after_two, cluster=LOCAL2)
    assert len(list(out.rglob("batch-*.npz"))) == 2
    assert cli.main(["surrogate", "generate", str(root / "cfg" / "surrogate.yaml"), "--out", str(out), "--quiet", "--cluster", "local:2"]) == 0
    assert "simulated 6 batches, 2 already present" in capsys.readouterr().out
    _same_dataset(out, reference)


def test_a_task_error_is_the_error_itself(ray_cluster, problem):
    """A task that raises on a worker raises the same error, with its own one-line message, here."""
    args = (problem.scene, problem.conditions[0].target, 80.0, 2.0, [0.0])
    with pytest.raises(ConfigError, match=r"^perturbation mode must be one of \('thesis', 'block'\), got 'bogus'$"):
        robustness(*args, n_seeds=1, mode="bogus", cluster=LOCAL2, n_periods=2, **problem.sim.evaluation_args(None))


def test_a_stopped_caller_ends_the_worker_of_a_running_task(ray_cluster, tmp_path):
    """A caller that stops reading (an error, Ctrl-C) cancels its tasks; a running one's worker process
    is ended rather than interrupted (an interrupt inside a first import would leave a half-imported
    module for every later task on that worker), and later tasks run on fresh workers."""

    def _pid_task(folder: str, k: int) -> int:  # nested: pickled by value for the workers
        """Task k: its worker's pid; task 0 writes it to ``folder`` first and then runs for a minute."""
        if k == 0:
            (Path(folder) / "running.pid").write_text(str(os.getpid()))
            time.sleep(60)
        return os.getpid()

    with session(LOCAL2) as runner:
        results = runner.map(_pid_task, str(tmp_path), [0, 1, 2])
        for _, pid in results:  # task 1 or 2: task 0 is running (its pid written) or queued
            break
        deadline = time.time() + 30
        while not (tmp_path / "running.pid").exists() and time.time() < deadline:
            time.sleep(0.1)
        running = int((tmp_path / "running.pid").read_text())
        results.close()  # the caller stops: the generator's finally cancels task 0
        deadline = time.time() + 30
        while _alive(running) and time.time() < deadline:
            time.sleep(0.2)
        assert not _alive(running)
        assert running not in {pid for _, pid in runner.map(_pid_task, str(tmp_path), [1, 2, 3, 4])}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_the_search_scan_on_the_cluster_equals_one_process(ray_cluster, tmp_path):
    from metarobo.search import _Search, search_from_config
    from tests.test_search import search_config

    cfg = search_config(families={"angle_deg": [10.0, 15.0, 20.0]})
    problem, settings = problem_from_config(cfg), search_from_config(cfg["search"])
    scans = [_Search(problem, settings, tmp_path / name, False, cfg["design"], cluster).scan() for name, cluster in (("one", None), ("many", LOCAL2))]
    assert len(scans[0]) == 18 and sum(r["cost_mm"] is not None for r in scans[0]) >= 12
    for a, b in zip(*scans):
        assert a["family"] == b["family"] and a.keys() == b.keys()
        for key in a.keys() - {"wall_s"}:
            assert b[key] == (a[key] if isinstance(a[key], (str, dict)) else pytest.approx(a[key], rel=1e-9, abs=1e-12)), key
    assert len((tmp_path / "many" / "scan.jsonl").read_text().splitlines()) == 18


def test_the_search_screening_and_starts_on_the_cluster_equal_one_process(ray_cluster, tmp_path):
    """Each screening run and each MMA start is one task; the stages' entries and histories written
    here are those of the one-process run (MMA is deterministic), and so is the result."""
    from metarobo.search import run_search, search_from_config
    from tests.test_search import search_config

    cfg = search_config(screen_starts=3, screen_maxeval=2)
    cfg["optimizer"]["maxeval"] = 18  # 3 screening runs of 2, 2 starts of 4, 4 for the refinement
    problem, settings = problem_from_config(cfg), search_from_config(cfg["search"])
    runs = {name: run_search(problem, settings, tmp_path / name, design_spec=cfg["design"], progress=False, cluster=cluster)
            for name, cluster in (("one", None), ("many", LOCAL2))}
    one, many = runs["one"], runs["many"]
    states = {d: json.loads((tmp_path / d / "state.json").read_text()) for d in ("one", "many")}
    assert "cluster_tasks" not in states["one"] and states["many"]["cluster_tasks"] == {"screen": 3, "start": 2}
    assert many.result.cost_best_mm == pytest.approx(one.result.cost_best_mm, rel=1e-9)
    np.testing.assert_allclose(many.result.x_best, one.result.x_best, rtol=1e-9, atol=1e-12)
    names = sorted(p.name for p in (tmp_path / "one").glob("*.jsonl"))
    assert [n for n in names if n.startswith(("screen", "start"))] and names == sorted(p.name for p in (tmp_path / "many").glob("*.jsonl"))
    for name in set(names) - {"scan.jsonl"}:  # the scan's families arrive in any order (the test above)
        a, b = ((tmp_path / d / name).read_text().splitlines() for d in ("one", "many"))
        assert len(a) == len(b), name
        for ra, rb in zip(map(json.loads, a), map(json.loads, b)):
            assert rb["cost_mm"] == pytest.approx(ra["cost_mm"], rel=1e-9), name


def test_a_study_stopped_in_one_process_resumes_on_the_cluster(ray_cluster, tmp_path, monkeypatch):
    """The task files are the same with and without --cluster: a sweep and a robustness study
    stopped after one task in this process finish on local:2 with the uninterrupted numbers."""
    import yaml
    from test_shards import ROBUSTNESS, STUDIES, SWEEP, assert_same_npz, stop_after

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(tiny_config()))
    assert cli.main(["optimize", str(cfg), "--out", str(tmp_path / "one"), "--maxeval", "1", "--quiet"]) == 0
    shutil.copytree(tmp_path / "one", tmp_path / "resumed")
    for verb, opts in ((("sweep", SWEEP), ("robustness", ROBUSTNESS))):
        assert cli.main([verb, str(tmp_path / "one"), *opts]) == 0
        with monkeypatch.context() as m:
            stop_after(m, 1)
            assert cli.main([verb, str(tmp_path / "resumed"), *opts]) == 130
        assert cli.main([verb, str(tmp_path / "resumed"), *STUDIES[verb], "--resume", "--cluster", "local:2"]) == 0
        assert_same_npz(tmp_path / "one" / verb / f"{verb}.npz", tmp_path / "resumed" / verb / f"{verb}.npz")


def test_multigait_verification_on_the_cluster_equals_one_batch(ray_cluster, monkeypatch):
    """``verify`` inside ``ambient(local:2)``: one task per design, the numbers of the one batch."""
    from test_surrogate import SCENE

    from metarobo import multigait
    from metarobo.cluster import ambient, gather
    from metarobo.multigait import verify

    cuts: list[tuple] = []
    monkeypatch.setattr(multigait, "gather", lambda spec, fn, shared, items: cuts.append((spec, len(items))) or gather(spec, fn, shared, items))

    problem = problem_from_config(SCENE)
    g = np.random.default_rng(0)
    xs = np.stack([problem.x0 + 0.02 * g.standard_normal(problem.x0.shape) * (k > 0) for k in range(3)])
    one = verify(problem, xs)
    with ambient(LOCAL2):
        many = verify(problem, xs)
    assert cuts == [(None, 1), (LOCAL2, 3)]
    for a, b in zip(one, many):
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)


def test_multigait_command_on_the_cluster_writes_the_same_result(ray_cluster, tmp_path):
    import copy
    import json

    import yaml
    from test_surrogate import SCENE

    cfg = {**copy.deepcopy(SCENE), "search": {"simulator_only": {"maxeval": 1},
                                              "surrogate_assisted": {"checkpoint": "none.ckpt", "surrogate_config": "none.yaml"}}}
    (tmp_path / "mg.yaml").write_text(yaml.safe_dump(cfg))
    results = []
    for name, extra in (("one", []), ("cluster", ["--cluster", "local:2"])):
        assert cli.main(["multigait", str(tmp_path / "mg.yaml"), "--out", str(tmp_path / name), "--only", "simulator_only", "--quiet", *extra]) == 0
        results.append(json.loads((tmp_path / name / "result.json").read_text()))
    for key, field in (("start", "costs_mm"), ("start", "signed_area_mm2"), ("simulator_only", "cost_cw_mm"), ("simulator_only", "cost_ccw_mm")):
        np.testing.assert_allclose(results[1][key][field], results[0][key][field], rtol=1e-9, err_msg=f"{key}.{field}")
    paths = [np.load(tmp_path / name / "simulator_only" / "paths_mm.npy") for name in ("one", "cluster")]
    np.testing.assert_allclose(paths[1], paths[0], rtol=1e-9, atol=1e-12)
