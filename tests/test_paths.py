"""Target curves, phase sampling and path costs (no simulation)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from metarobo.errors import ConfigError
from metarobo.paths import (
    Target,
    curve_parameters,
    ellipse,
    figure_eight,
    fourier_cost,
    from_file,
    l2_cost,
    periodicity,
    phase_free_cost,
    sample_times,
    signed_area,
    target_from_config,
)


def test_figure_eight_points_follow_thesis_eq3():
    t = figure_eight(10.0, 5.0, n_points=51).points
    theta = 2 * math.pi * torch.arange(51, dtype=torch.float64) / 51
    assert torch.allclose(t[:, 0], 10 * torch.cos(theta))
    assert torch.allclose(t[:, 1], 5 * torch.sin(theta) * torch.cos(theta))


def test_direction_and_phase0_set_parameter_order():
    assert torch.allclose(curve_parameters(4, "cw"), -torch.tensor([0.0, 0.5, 1.0, 1.5], dtype=torch.float64) * math.pi)
    assert torch.allclose(curve_parameters(4, "ccw", phase0=1.0)[0], torch.tensor(1.0, dtype=torch.float64))


def test_l2_cost_zero_on_target_and_hand_value():
    t = ellipse(10.0, 5.0, n_points=51).points
    assert float(l2_cost(t, t)) < 1e-9
    p = t.clone()
    p[0] += torch.tensor([3.0, 0.0], dtype=torch.float64)
    p[7] += torch.tensor([0.0, -4.0], dtype=torch.float64)
    p[9] += torch.tensor([1.0, 2.0], dtype=torch.float64)
    assert float(l2_cost(p, t)) == pytest.approx(math.sqrt(9 + 16 + 1 + 4), rel=1e-12)


def test_l2_cost_batched():
    t = ellipse(2.0, 1.0, n_points=11).points
    p = torch.stack([t, t + 1.0])
    assert torch.allclose(l2_cost(p, t), torch.tensor([0.0, math.sqrt(2 * 11)], dtype=torch.float64), atol=1e-9)


def test_phase_free_cost_is_soft_minimum_over_shifts():
    t = figure_eight(10.0, 5.0, n_points=21).points
    g = torch.Generator().manual_seed(1)
    p = torch.roll(t, 5, 0) + 0.3 * torch.randn(t.shape, generator=g, dtype=torch.float64)
    exact = min(float(l2_cost(p, torch.roll(t, k, 0))) for k in range(21))
    tau = 0.05
    soft = float(phase_free_cost(p, t, temperature_mm=tau))
    assert exact <= soft <= exact + tau * math.log(21) + 1e-12
    assert float(phase_free_cost(torch.roll(t, 3, 0), t, 0.01)) < 0.01 * math.log(21) + 1e-9
    assert float(phase_free_cost(p, t, 1e-3)) == pytest.approx(exact, abs=1e-3 * math.log(21))


def test_phase_free_cost_is_differentiable():
    t = ellipse(2.0, 1.0, n_points=7).points
    g = torch.Generator().manual_seed(2)
    p = (t + 0.2 * torch.randn(t.shape, generator=g, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: phase_free_cost(x, t, 0.3), (p,))


def test_fourier_cost_ignores_shift_and_translation_not_direction():
    t = ellipse(10.0, 5.0, n_points=31).points
    moved = torch.roll(t, 7, 0) + torch.tensor([3.0, -2.0], dtype=torch.float64)
    assert float(fourier_cost(moved, t)) < 1e-9
    reverse = ellipse(10.0, 5.0, n_points=31, direction="cw").points
    assert float(fourier_cost(reverse, t)) > 1.0
    assert float(fourier_cost(figure_eight(10.0, 5.0, 31).points, t)) > 1.0
    with pytest.raises(ConfigError, match="n_modes"):
        fourier_cost(t, t, n_modes=20)


def test_signed_area_sign_gives_direction():
    ccw = ellipse(10.0, 5.0, n_points=400).points
    cw = ellipse(10.0, 5.0, n_points=400, direction="cw").points
    assert float(signed_area(ccw)) == pytest.approx(math.pi * 50, rel=1e-3)
    assert float(signed_area(cw)) == pytest.approx(-math.pi * 50, rel=1e-3)
    assert abs(float(signed_area(figure_eight(10, 5, 51).points))) < 1e-9


def test_sample_times_last_period_phases():
    times = sample_times(torch.tensor([20.0, 25.0], dtype=torch.float64), 5, 3)
    assert times.shape == (2, 15)
    assert float(times[0, 0]) == 0.0
    expected = 2 / 20.0 + torch.arange(5, dtype=torch.float64) / (5 * 20.0)
    assert torch.allclose(times[0, -5:], expected)


def test_periodicity_measure():
    t = ellipse(2.0, 1.0, n_points=9).points
    samples = torch.stack([t, t + torch.tensor([0.0, 0.2], dtype=torch.float64)])
    assert float(periodicity(samples, 2.0)) == pytest.approx(0.1)


def test_target_needs_three_points_and_valid_keys():
    with pytest.raises(ConfigError, match="at least 3 points"):
        figure_eight(n_points=2)
    with pytest.raises(ConfigError, match="at least 3 points"):
        Target(torch.zeros(2, 2))
    with pytest.raises(ConfigError, match="direction"):
        target_from_config({"type": "ellipse", "direction": "sideways"})
    with pytest.raises(ConfigError, match="unknown keys"):
        target_from_config({"type": "ellipse", "ra": 3})
    with pytest.raises(ConfigError, match="unknown target type"):
        target_from_config({"type": "spiral"})


@pytest.mark.parametrize("suffix", [".csv", ".npy"])
def test_file_target_resampled_by_arc_length(tmp_path, suffix):
    s = np.sort(np.random.default_rng(0).uniform(0, 2 * np.pi, 300))  # uneven sampling of a circle
    pts = np.stack([3 + 2 * np.cos(s), 2 * np.sin(s)], -1)
    path = tmp_path / f"curve{suffix}"
    if suffix == ".csv":
        np.savetxt(path, pts, delimiter=",", header="x_mm,y_mm")
    else:
        np.save(path, pts)
    t = target_from_config({"type": "file", "path": path.name, "n_points": 20}, base_dir=tmp_path).points.numpy()
    assert t.shape == (20, 2)
    assert np.allclose(t.mean(0), 0.0, atol=1e-9)
    steps = np.linalg.norm(np.diff(np.vstack([t, t[:1]]), axis=0), axis=1)
    assert steps.std() / steps.mean() < 0.02
    assert float(signed_area(torch.as_tensor(t))) > 0
    cw = from_file(path, 20, "cw").points
    assert float(signed_area(cw)) < 0
    with pytest.raises(ConfigError, match="does not exist"):
        from_file(tmp_path / "missing.csv")
