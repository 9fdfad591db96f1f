"""The torch.compile path gives the eager trajectory (opt-in: pytest -m slow; compiling costs ~30 s)."""

import pytest
import torch

from conftest import small_scene
from metarobo.simulate import simulate


@pytest.mark.slow
def test_compiled_matches_eager():
    sc = small_scene(n_cols=3, n_rows=2)
    a = simulate(sc, 0.01, n_out=5)
    b = simulate(sc, 0.01, n_out=5, compile=True)
    assert torch.allclose(a.q, b.q, atol=1e-12)
