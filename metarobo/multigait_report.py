"""The multi-gait study behind ``metarobo multigait``: the two searches of :mod:`metarobo.multigait`
(simulator-only MMA and surrogate-assisted) from the same start, with simulator-verified costs,
wall times, a table and the f-A map of both gaits (see docs/surrogate.md)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
import yaml

from metarobo.multigait import global_search_settings, search_settings, simulator_only, surrogate_assisted, surrogate_costs, verify

__all__ = ["SEARCHES", "run_study"]

SEARCHES = ("simulator_only", "surrogate_assisted")


def _problem_part(text: str) -> dict:
    """A config without its ``search:`` section (what defines the problem both searches solve)."""
    return {k: v for k, v in (yaml.safe_load(text) or {}).items() if k != "search"}


def _out_dir(out: Path, cfg_text: str, force: bool) -> Path:
    """A new folder, or one holding a run of the same problem (searches finished there are kept;
    the search settings may differ, each search's summary records its own)."""
    from metarobo.outputs import OutputExistsError, prepare_out_dir

    copy = out / "config.yaml"
    if not force and copy.exists() and _problem_part(copy.read_text()) == _problem_part(cfg_text):
        return out
    if not force and out.exists() and any(out.iterdir()):
        raise OutputExistsError(f"output folder {out} holds another run; use --force to overwrite it")
    return prepare_out_dir(out, force=force)


def run_study(config: str | Path, out: str | Path, only: str | None = None, force: bool = False, map_n: int = 9, progress: bool = True) -> dict:
    """Both searches of a multi-gait config (or ``only`` one) from the same start into ``out``: one
    subfolder per search (a search already finished there is kept), ``result.json``, ``result.md``
    (the table), ``paths.png``, each search's ``design.png`` (its start family's design and the
    found one) and, with a checkpoint trained over f and A ranges, ``fa_map.png`` (``map_n`` frequencies).
    Returns the result mapping."""
    from metarobo.config import load_checked
    from metarobo.errors import ConfigError
    from metarobo.geometry import Design
    from metarobo.optimize import problem_from_config
    from metarobo.outputs import write_json
    from metarobo.plot import plot_geometry

    cfg = load_checked(config, "multigait")
    maxeval, sur = search_settings(cfg)
    global_search = global_search_settings(cfg)
    if sur is None and only != "simulator_only":
        raise ConfigError(f"{config}: no search.surrogate_assisted section: run only the simulator-only search (--only simulator_only)")
    out = _out_dir(Path(out), Path(config).read_text(), force)
    (out / "config.yaml").write_text(Path(config).read_text())
    problem = problem_from_config(cfg, maxeval=maxeval)
    costs0, areas0, paths0 = verify(problem, problem.x0[None])
    summaries, designs = {}, {}
    for name in SEARCHES:
        folder = out / name
        done = folder / "summary.json"
        if done.exists():
            summaries[name] = json.loads(done.read_text())
            designs[name] = Design.load(folder / "design.npy").corners.numpy()
            continue
        if only not in (None, name):
            continue
        folder.mkdir(exist_ok=True)
        if name == "simulator_only":
            res = simulator_only(problem, folder, progress, global_search, cfg.get("design"))
            settings = {"maxeval": maxeval, "global_search": None if global_search is None else dataclasses.asdict(global_search)}
        else:
            assert sur is not None  # refused above
            res = surrogate_assisted(problem, sur, folder, progress)
            settings = sur.__dict__
        own = res.problem or problem  # the problem its design vector belongs to
        design = own.unpack(torch.as_tensor(res.x))[0]
        design.save(folder / "design.npy")
        np.save(folder / "paths_mm.npy", res.paths_mm)
        np.save(folder / "targets_mm.npy", own.targets.numpy())  # at the drive phases it was scored with
        plot_geometry(folder / "design.png", own.base.corners.numpy(), design.corners.detach().numpy(), own.scene)
        summaries[name] = {**res.summary(own), "settings": settings, "verification": own.verify(res.x)}
        write_json(done, summaries[name])
        designs[name] = design.corners.detach().numpy()
    start = {"costs_mm": costs0[0].tolist(), "signed_area_mm2": areas0[0].tolist(), "cost_total_mm": float(costs0[0] @ problem.weights.numpy())}
    result = {name: summaries[name] for name in SEARCHES if name in summaries}
    result["start"] = start
    result["conditions"] = [{"frequency_hz": c.frequency_hz, "amplitude_mm": c.amplitude_mm, "target": c.target.name, "weight": c.weight,
                             "target_size_mm": c.target.size_mm} for c in problem.conditions]
    if all(n in summaries for n in SEARCHES):
        a, b = summaries["simulator_only"], summaries["surrogate_assisted"]
        result["wall_ratio_surrogate_over_simulator"] = b["wall_s"] / a["wall_s"]
        result["surrogate_at_least_as_good"] = b["cost_total_mm"] <= a["cost_total_mm"]
    if sur is not None:
        result["surrogate_offline"] = _offline_cost(sur.checkpoint)
    # a global search's history holds vectors of its start families' problems (and shifted targets): not comparable here
    if sur is not None and global_search is None and Path(sur.checkpoint).exists() and (out / "simulator_only" / "history.jsonl").exists():
        result["surrogate_on_simulator_only_designs"] = _surrogate_vs_history(problem, sur, out / "simulator_only" / "history.jsonl")
    write_json(out / "result.json", result)
    _table(out / "result.md", result)
    paths = {"start": paths0[0], **{n: np.load(out / n / "paths_mm.npy") for n in summaries}}
    targets = {n: np.load(out / n / "targets_mm.npy") for n in summaries if (out / n / "targets_mm.npy").exists()}
    _plot_paths(out / "paths.png", problem, paths, {"start": start, **summaries}, targets)
    if sur is not None and Path(sur.checkpoint).exists() and designs and _maps_drives(sur):
        _plot_fa_map(out / "fa_map.png", problem, sur, designs, paths, map_n)
    return result


def _maps_drives(sur) -> bool:
    """Whether the surrogate was trained over ranges of f and A (an f-A map is then inside its data);
    one trained at the conditions' drives only (``dataset.drive: conditions``) knows nothing between them."""
    from metarobo.surrogate import load_experiment

    return load_experiment(sur.surrogate_config).data.drive == "sampled"


def _offline_cost(checkpoint: str) -> dict:
    """What the surrogate cost to make, from the train.json next to its checkpoint (if any)."""
    card = Path(checkpoint).with_name("train.json")
    return json.loads(card.read_text()) if card.exists() else {"note": f"no train.json next to {checkpoint}"}


def _surrogate_vs_history(problem, sur, history: Path) -> dict:
    """Surrogate costs against the simulator costs recorded for every design the simulator-only MMA
    visited (no new simulation): mean and max absolute error (mm) per condition."""
    from metarobo.optimize import load_history
    from metarobo.surrogate import load_surrogate

    module = load_surrogate(sur.checkpoint)
    # failed trial simulations are in the history with null costs: nothing to compare there
    records = [r for r in load_history(history) if r.get("costs_mm") is not None and None not in r["costs_mm"]]
    corners = torch.stack([problem.unpack(torch.as_tensor(r["x"], dtype=torch.float64))[0].corners for r in records])
    with torch.no_grad():
        pred = surrogate_costs(module, problem, corners).numpy()
    sim = np.asarray([r["costs_mm"] for r in records])
    err = np.abs(pred - sim)
    return {"n_designs": len(records), "cost_abs_error_mean_mm": err.mean(0).tolist(), "cost_abs_error_max_mm": err.max(0).tolist(),
            "simulator_costs_mm": sim.tolist(), "surrogate_costs_mm": pred.tolist()}


def _table(path: Path, result: dict) -> None:
    rows = ["| search | cost CW (mm) | cost CCW (mm) | total (mm) | directions ok | wall (s) | CPU (s) | simulations |", "|---|---|---|---|---|---|---|---|"]
    s = result["start"]
    rows.append(f"| start | {s['costs_mm'][0]:.4g} | {s['costs_mm'][1]:.4g} | {s['cost_total_mm']:.4g} | | | | 1 |")
    for name in SEARCHES:
        if name in result:
            r = result[name]
            rows.append(f"| {name} | {r['cost_cw_mm']:.4g} | {r['cost_ccw_mm']:.4g} | {r['cost_total_mm']:.4g} | {r['direction_ok']} |"
                        f" {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['n_simulations']} |")
    if "wall_ratio_surrogate_over_simulator" in result:
        rows.append(f"\nwall-time ratio surrogate-assisted / simulator-only: {result['wall_ratio_surrogate_over_simulator']:.3f}")
    path.write_text("\n".join(rows) + "\n")


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_paths(path: Path, problem, paths: dict, summaries: dict, targets: dict) -> None:
    """Simulator paths of each design at each condition against the targets; ``targets`` (mm, per
    search) are the targets at the drive phases a search scored with (a cross marks their phase-0
    point in the search's colour) where they differ from the config's."""
    plt = _figure()
    C = len(problem.conditions)
    fig, axes = plt.subplots(1, C, figsize=(4.5 * C, 5.5))
    for c, ax in enumerate(np.atleast_1d(axes)):
        tg = problem.targets[c].numpy()
        ax.plot(*np.vstack([tg, tg[:1]]).T, "k--", lw=1.5, label="target")
        ax.plot(*tg[0], "ko")
        for name, p in paths.items():
            cost = summaries[name]["costs_mm"][c] if isinstance(summaries[name]["costs_mm"], list) else list(summaries[name]["costs_mm"].values())[c]
            line = ax.plot(*np.vstack([p[c], p[c][:1]]).T, label=f"{name} ({cost:.3g} mm)")[0]
            ax.plot(*p[c][0], "o", color=line.get_color())
            if name in targets and not np.allclose(targets[name][c], tg):
                ax.plot(*targets[name][c][0], "x", color=line.get_color(), ms=9, mew=2)
        cond = problem.conditions[c]
        ax.set(title=f"{cond.frequency_hz:g} Hz, A = {cond.amplitude_mm:g} mm", xlabel="x (mm)", ylabel="y (mm)", aspect="equal")
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.15))
    fig.suptitle("simulator-verified endeffector paths (dot: drive phase 0; cross: a search's target point at phase 0)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_fa_map(path: Path, problem, sur, designs: dict, paths: dict, n_f: int) -> None:
    """Thesis Fig. 10 style: endeffector paths over an f-A grid for each final design, predicted by
    the surrogate (colour: blue CW, red CCW), with the simulator-verified paths at the two gaits (black);
    the glyphs share one scale per axis (largest path = 0.45 of a cell), so shapes are stretched alike."""
    from metarobo.paths import signed_area
    from metarobo.surrogate import load_experiment, load_surrogate

    module = load_surrogate(sur.checkpoint)
    data = load_experiment(sur.surrogate_config).data
    fs = np.linspace(*data.frequency_hz, n_f)
    amps = np.linspace(*data.amplitude_mm, 5)
    plt = _figure()
    fig, axes = plt.subplots(1, len(designs), figsize=(6 * len(designs), 4.5), squeeze=False)
    for ax, (name, corners) in zip(axes[0], designs.items()):
        F, A = np.meshgrid(fs, amps)
        with torch.no_grad():
            pred = module.predict_mm(torch.as_tensor(corners, dtype=torch.float32).expand(F.size, -1, -1, -1),
                                     torch.as_tensor(F.ravel(), dtype=torch.float32), torch.as_tensor(A.ravel(), dtype=torch.float32)).double()
        area = signed_area(pred).numpy()
        peak = max(float(pred.abs().max()), 1e-9)
        sx, sy = 0.45 * (fs[1] - fs[0]) / peak, 0.45 * (amps[1] - amps[0]) / peak  # one glyph scale per axis for all cells
        for k, (f, a) in enumerate(zip(F.ravel(), A.ravel())):
            p = pred[k].numpy()
            ax.plot(f + sx * p[:, 0], a + sy * p[:, 1], color="tab:red" if area[k] > 0 else "tab:blue", lw=1)
        for c, cond in enumerate(problem.conditions):
            p = paths[name][c]
            ax.plot(cond.frequency_hz + sx * p[:, 0], cond.amplitude_mm + sy * p[:, 1], "k", lw=2)
            ax.plot(cond.frequency_hz, cond.amplitude_mm, "k+", ms=10)
        ax.set(title=f"{name}: surrogate map (red CCW, blue CW), simulator at the gaits (black)", xlabel="frequency (Hz)", ylabel="amplitude (mm)")
        ax.title.set_fontsize(8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
