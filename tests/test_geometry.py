import math

import numpy as np
import pytest
import torch

from metarobo.geometry import (
    BondShifts,
    Design,
    DesignError,
    FreeCorners,
    rotating_squares,
)


def test_rotating_squares_hinges_and_mass():
    d = rotating_squares(13, 7, 15.0)
    assert d.corners.shape == (91, 4, 2)
    assert d.n_hinges == 12 * 7 + 13 * 6
    assert torch.allclose(d.hinge_vectors().norm(dim=-1), torch.full((d.n_hinges,), 2.25, dtype=torch.float64))
    h = (15 - 2.25) / (2 * math.cos(math.radians(15)))
    mp = d.mass_properties(1.0)
    side2 = 2 * h * h
    assert torch.allclose(mp.area, torch.full((91,), side2, dtype=torch.float64))
    assert torch.allclose(mp.inertia, torch.full((91,), side2 * side2 / 6, dtype=torch.float64))  # square: m s^2/6
    assert torch.allclose(mp.centroid[14], torch.tensor([15.0, 15.0], dtype=torch.float64))
    d.validate()


def test_mass_properties_differentiable():
    d = rotating_squares(3, 2)
    c = d.corners.clone().requires_grad_(True)
    Design(c, 3, 2).mass_properties().inertia.sum().backward()
    assert torch.isfinite(c.grad).all() and c.grad.abs().sum() > 0


def _bad(mutator, match):
    d = rotating_squares(3, 3)
    c = d.corners.clone()
    mutator(c)
    with pytest.raises(DesignError, match=match):
        Design(c, 3, 3).validate()


def test_validation_names_the_block():
    _bad(lambda c: c.__setitem__((4, 0, 0), float("nan")), r"block 4 .*non-finite")
    _bad(lambda c: c.__setitem__(4, c[4].flip(0)), r"block 4 .*clockwise")
    _bad(lambda c: c.__setitem__((4, 1), c[4].mean(0) - 0.2 * (c[4, 1] - c[4].mean(0))), r"block 4 .*non-convex")
    _bad(lambda c: c.__setitem__(4, c[4][[0, 2, 1, 3]]), r"block 4 .*self-intersecting")
    _bad(lambda c: c.__setitem__(5, c[5] - torch.tensor([5.0, 0.0], dtype=torch.float64)), r"block 4 .*overlaps.*block 5")
    _bad(lambda c: c.__setitem__((4, 0), c[5, 2]), r"hinge .* length 0")


def test_unknown_block_id():
    d = rotating_squares(3, 3)
    with pytest.raises(DesignError, match="unknown .*id 9"):
        d.check_block(9)


def test_save_load_roundtrip(tmp_path):
    d = rotating_squares(5, 3, 10.0)
    for name in ("d.npy", "d.csv"):
        d.save(tmp_path / name)
        back = Design.load(tmp_path / name)
        assert (back.n_cols, back.n_rows) == (5, 3)
        assert torch.allclose(back.corners, d.corners, atol=1e-12)


def test_corrupt_file(tmp_path):
    p = tmp_path / "bad.npy"
    p.write_bytes(b"not a numpy file")
    with pytest.raises(DesignError, match="could not read"):
        Design.load(p)
    np.save(tmp_path / "shape.npy", np.zeros((3, 3)))
    with pytest.raises(DesignError, match="expected shape"):
        Design.load(tmp_path / "shape.npy")


def test_parametrisations():
    d = rotating_squares(4, 3)
    fc = FreeCorners(d)
    assert torch.equal(fc.to_design(fc.to_vector()).corners, d.corners)
    bs = BondShifts(d)
    x = torch.randn(bs.size, dtype=torch.float64) * 0.1
    d2 = bs.to_design(x)
    # a bond shift keeps every hinge vector
    assert torch.allclose(d2.hinge_vectors(), d.hinge_vectors(), atol=1e-12)
    assert not torch.allclose(d2.corners, d.corners)
