"""Physical effects: a scene simulates exactly the effects it lists."""

from metarobo.effects.base import Effect, Term
from metarobo.effects.block_contact import BlockContact
from metarobo.effects.contact import Contact
from metarobo.effects.floor import Floor, FloorFriction
from metarobo.effects.gravity import Gravity
from metarobo.effects.ground_damping import GroundDamping
from metarobo.effects.hinges import STIFFNESS_SETS, Hinges
from metarobo.effects.relative_damping import RelativeDamping

#: config name -> effect class
EFFECTS: dict[str, type[Effect]] = {cls.name: cls for cls in (Hinges, GroundDamping, RelativeDamping, Contact, BlockContact, Gravity, Floor,
                                                              FloorFriction)}

__all__ = ["EFFECTS", "STIFFNESS_SETS", "BlockContact", "Contact", "Effect", "Floor", "FloorFriction", "Gravity", "GroundDamping", "Hinges",
           "RelativeDamping", "Term"]
