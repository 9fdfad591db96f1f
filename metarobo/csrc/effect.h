// The interface of a native effect (see effects.h, the registry, and docs/architecture.md "Adding an
// effect"). An effect is one header: its slots as an X-macro, the law of one item templated on the
// scalar, and a struct deriving from metarobo_effect::Base whose static templated members the Verlet run
// and its adjoint (verlet_adjoint.cpp) call for every registered effect, in registry order:
//
//   #define METAROBO_TOY_SLOTS(P, W, R, C) P(kt)   // P: batch-last parameter tensors, W: world tensors,
//                                                   // R(ID, name): rows of the stacked world slot named
//                                                   // after the effect, C(ID, name): float64 constants
//   struct Effect : metarobo_effect::Base {
//     static constexpr const char* name = "toy";  // the torch effect (metarobo/effects) declaring the slots
//     template <typename T> struct Data { const T* k = nullptr; };  // what the effect keeps per run
//     bind(in, d)                        shape checks and pointers (in.p.<slot>, in.w.<slot>: the tensors,
//                                        in.c.<const>: the constants, in.M: the model, in.check(...))
//     forces(M, d, q, cs, pp, Q)         add the generalised forces at state q (cs: half angles, pp: p_pred)
//     power(M, d, q, cs, pp, pd)         the dissipated power (the energy books)
//     forces_vjp(M, d, q, cs, pp, w, G)  their reverse for the force cotangent w: into G.gq, G.gpp, and
//                                        the parameter cotangents G.p.<slot>, G.w.<slot>
//   };
//
// Every member has a no-op default here, so an effect defines only the phases it has. The slots are
// reached by name through the (dependent) model and gradient types: M.prm.<slot>, G.p.<slot>; nothing
// outside the effect's own header names them. The calls are plain static template calls expanded per
// registry entry (no virtual dispatch, no std::function): the per-item loops inline as before.
#pragma once

#include <cstdint>

// an X-macro argument that drops its item
#define METAROBO_NONE(...)
#define METAROBO_ROW_ENUM(id, name) id,
// the rows of an effect's stacked world slot as an enum at the current scope: ID, ..., kRows
#define METAROBO_ROWS(SLOTS) enum Row { SLOTS(METAROBO_NONE, METAROBO_NONE, METAROBO_ROW_ENUM, METAROBO_NONE) kRows };

namespace metarobo_effect {

struct Base {
  template <typename T>
  struct Data {};
  // extra state rows after the 3n block rows the effect adds (in: the tensors, before the model exists)
  template <typename In>
  static int64_t extra_rows(const In&) { return 0; }
  template <typename In, typename D>
  static void bind(In&, D&) {}
  // whether the forces read the block velocities M.world.V (friction, damped strut rows, relative
  // damping: the free rows' p_pred / m, the driven rows' prescribed rates, the strut-derived rows')
  template <typename D>
  static bool velocities(const D&) { return false; }
  template <typename M, typename D, typename T>
  static void forces(const M&, const D&, const T*, const T*, const T*, T*) {}
  // dissipated power (N mm/s) into pd (B) at state q (cs: half angles) and p_pred pp, after a step's
  // force evaluation (the block velocities M.world.V are the step's: the energy books)
  template <typename M, typename D, typename T>
  static void power(const M&, const D&, const T*, const T*, const T*, T*) {}
  // the adjoint's start: redirect cotangent pointers of G to the effect's scratch; its end: gather them
  // into the output pointers out
  template <typename M, typename D, typename G>
  static void begin_adjoint(const M&, const D&, G&) {}
  template <typename M, typename D, typename G>
  static void end_adjoint(const M&, const D&, const G&) {}
  template <typename M, typename D, typename T, typename G>
  static void forces_vjp(const M&, const D&, const T*, const T*, const T*, const T*, const G&) {}
  // a force linear in the momenta, F = -D p per row (viscous damping), for the time-symmetric substep of
  // the compositions (verlet4): add the rate D (1/s) into rate (R, B); and its reverse, the cotangent gD
  // (R, B) of the rate into G
  template <typename M, typename D, typename T>
  static void linear_rate(const M&, const D&, T*) {}
  template <typename M, typename D, typename T, typename G>
  static void linear_rate_vjp(const M&, const D&, const T*, const G&) {}
};

}  // namespace metarobo_effect
