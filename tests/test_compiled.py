"""The torch.compile path gives the eager trajectory and gradients, and reuses its graphs across
systems of the same shapes (opt-in: pytest -m slow; compiling costs tens of seconds)."""

import pytest
import torch
from conftest import small_scene

from metarobo.options import Checks, SaveAt, Solver
from metarobo.simulate import simulate


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["verlet", "euler"])
def test_compiled_steps_match_eager(solver):
    sc = small_scene(n_cols=3, n_rows=2)
    a = simulate(sc, 0.01, saveat=SaveAt(n_out=5), solver=Solver(solver))
    b = simulate(sc, 0.01, saveat=SaveAt(n_out=5), solver=Solver(solver), compile=True, backend="torch")
    assert torch.allclose(a.q, b.q, atol=1e-12)
    assert a.diagnostics["energy_balance_rel_error"] == pytest.approx(b.diagnostics["energy_balance_rel_error"], abs=1e-9)


@pytest.mark.slow
def test_compiled_gradient_matches_eager_and_graphs_are_reused():
    import torch._dynamo.utils

    def grad(scale: float, compile: bool) -> torch.Tensor:
        sc = small_scene(n_cols=3, n_rows=2)
        corners = (sc.design.corners * scale).requires_grad_(True)
        tr = simulate(sc.replace(design=sc.design.with_corners(corners)), 0.01, saveat=SaveAt(n_out=5), checks=Checks(energy=False), compile=compile,
                      backend="torch")
        tr.endeffector_path().square().sum().backward()
        return corners.grad

    assert torch.allclose(grad(1.0, False), grad(1.0, True), rtol=1e-9, atol=1e-12)
    frames = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    assert torch.allclose(grad(1.01, False), grad(1.01, True), rtol=1e-9, atol=1e-12)  # another system, same shapes
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == frames  # no recompilation
