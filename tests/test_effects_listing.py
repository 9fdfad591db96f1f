"""A scene simulates only the effects it lists."""

import pytest
from conftest import Contact, GroundDamping, Hinges, RelativeDamping, small_scene

from metarobo.effects import BlockContact
from metarobo.effects.block_contact import BlockContactTerm
from metarobo.effects.contact import ContactTerm
from metarobo.effects.ground_damping import GroundDampingTerm
from metarobo.effects.relative_damping import RelativeDampingTerm
from metarobo.options import Checks, SaveAt
from metarobo.simulate import simulate


@pytest.mark.parametrize("absent,term_cls", [("relative", RelativeDampingTerm), ("contact", ContactTerm), ("ground", GroundDampingTerm),
                                             ("block", BlockContactTerm)])
def test_unlisted_effect_never_evaluated(monkeypatch, absent, term_cls):
    listed = {"relative": RelativeDamping(), "contact": Contact(), "ground": GroundDamping(), "block": BlockContact()}
    calls = {"n": 0, "energy": 0}

    def spy(self, kin, out):
        calls["n"] += 1

    def energy_spy(self, kin):
        calls["energy"] += 1

    monkeypatch.setattr(term_cls, "force", spy)
    monkeypatch.setattr(term_cls, "energy", energy_spy)
    effects = (Hinges(),) + tuple(v for k, v in listed.items() if k != absent)
    # the torch path, where the terms' own force and energy run (every listed effect is native too, and
    # there only the initial force is the term's)
    simulate(small_scene(n_cols=3, n_rows=2, effects=effects), 0.002, saveat=SaveAt(n_out=3), backend="torch")
    assert calls == {"n": 0, "energy": 0}
    # and when listed, it is evaluated at every force evaluation
    tr = simulate(small_scene(n_cols=3, n_rows=2, effects=effects + (listed[absent],)), 0.002, saveat=SaveAt(n_out=3), checks=Checks(energy=False),
                  backend="torch")
    assert calls["n"] == tr.diagnostics["n_force_evals"]


def test_scene_without_hinges_is_refused():
    from metarobo.errors import ConfigError
    from metarobo.scene import scene_from_config

    with pytest.raises(ConfigError, match="no 'hinges'"):
        scene_from_config({"grid": {"n_cols": 3, "n_rows": 2}, "effects": ["ground_damping"]})
