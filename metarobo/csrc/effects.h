// The registry of native effects: one entry per effect, in layout order (and the order their forces
// add up). E(ID, struct, X): METAROBO_<ID>_SLOTS is the effect's slot list (its header), struct its
// metarobo_effect::Base. layout.h generates the slot enums, the pointer structs and metarobo::layout()
// from it; verlet_adjoint.cpp binds, runs and reverses every entry through it.
// The system (its geometry and masses) comes first and the struts second: the world list starts with the
// strut index (the only world tensor not cut by design, metarobo/native/layout.py).
#pragma once

#include "block_contact.h"
#include "contact_barrier.h"
#include "floor.h"
#include "gravity.h"
#include "ground_damping.h"
#include "hinge.h"
#include "relative_damping.h"
#include "strut.h"
#include "system_slots.h"

#define METAROBO_EFFECTS(E, X)                        \
  E(SYSTEM, metarobo_system::Effect, X)               \
  E(STRUT, metarobo_strut::Effect, X)                 \
  E(HINGE, metarobo_hinge::Effect, X)                 \
  E(CONTACT, metarobo_contact::Effect, X)             \
  E(BLOCK_CONTACT, metarobo_block_contact::Effect, X) \
  E(GRAVITY, metarobo_gravity::Effect, X)             \
  E(FLOOR, metarobo_floor::Effect, X)                 \
  E(GROUND_DAMPING, metarobo_damping::Effect, X)      \
  E(RELATIVE_DAMPING, metarobo_reldamp::Effect, X)
