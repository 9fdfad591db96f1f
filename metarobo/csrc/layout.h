// The native operators' parameter layout, defined once: every list below names the slots in order, the
// enums and pointer structs are generated from it, and metarobo::layout() exports the names, which
// metarobo/native/layout.py reads at load time to assemble the tensors by name from what the effects
// declare (Term.native_params). A new slot goes here and into its effect's native_params, nowhere else.
#pragma once

#include <initializer_list>
#include <string>

// batch-last parameter tensors of verlet_run / verlet_adjoint (empty: the effect is absent):
// centroids (n,2,B), arms0 (n,4,2,B) and the masses m (nz,B) from the system; hinge v0 (H,2,B), l0, ks,
// kg (= k_shear l0^2), kr (H,B); contact ck, void1, void2 (H,B); ground damping cz (nz,B)
#define METAROBO_PARAMS(X) X(centroids) X(arms0) X(v0) X(l0) X(ks) X(kg) X(kr) X(ck) X(void1) X(void2) X(cz) X(m)
// the world (struts, gravity, floor): strut index (S,4) int64 (block a, block b, pinned, first state row),
// strut parameters (S,kStrutParams,B), strut-row damping (S,4,B), strut signals (steps,S,3,B), gravity
// weight (n,2,B), floor (kFloorParams,B); [] without any of them
#define METAROBO_WORLD(X) X(strut_index) X(strut) X(strut_damping) X(strut_signals) X(gravity) X(floor)
// rows of the stacked "strut" slot: weights wa, wb, rest length l0 (mm), direction e0 (2), reference
// centroids xa, xb (2 each, mm), reduced mass mr and total mass mt (Mg)
#define METAROBO_STRUT(X) X(WA, wa) X(WB, wb) X(L0, l0) X(E0X, e0x) X(E0Y, e0y) X(XAX, xax) X(XAY, xay) X(XBX, xbx) \
  X(XBY, xby) X(MR, mr) X(MT, mt)
// rows of the stacked "floor" slot: stiffness (N/mm per corner), height (mm), mu, normal damping (N s/mm)
#define METAROBO_FLOOR(X) X(FK, k) X(FH, height) X(FMU, mu) X(FCN, c_n)
// float64 constants (kConsts,): contact cutoff, width = cutoff - minimum, x_min (rad, rad, 1); floor
// delta (mm); friction slip velocity squared (mm^2/s^2) and whether friction is on (0/1)
#define METAROBO_CONSTS(X) X(CUTOFF, cutoff) X(WIDTH, width) X(X_MIN, x_min) X(DELTA, floor_delta) X(VS2, slip_vs2) \
  X(FRICTION, friction)

namespace metarobo_layout {

#define METAROBO_ENUM(name) P_##name,
enum Param { METAROBO_PARAMS(METAROBO_ENUM) kParams };
#undef METAROBO_ENUM
#define METAROBO_ENUM(name) W_##name,
enum WorldSlot { METAROBO_WORLD(METAROBO_ENUM) kWorld };
#undef METAROBO_ENUM
#define METAROBO_ENUM(id, name) id,
enum StrutParam { METAROBO_STRUT(METAROBO_ENUM) kStrutParams };
enum FloorParam { METAROBO_FLOOR(METAROBO_ENUM) kFloorParams };
enum Const { METAROBO_CONSTS(METAROBO_ENUM) kConsts };
#undef METAROBO_ENUM

// the parameter tensors' data, by name: const T (the parameters) or T (their cotangents)
template <typename P>
struct ParamPtrs {
#define METAROBO_FIELD(name) P* name;
  METAROBO_PARAMS(METAROBO_FIELD)
#undef METAROBO_FIELD
};

template <typename P, typename Get>
ParamPtrs<P> param_ptrs(Get&& get) {
#define METAROBO_GET(name) get(P_##name),
  return {METAROBO_PARAMS(METAROBO_GET)};
#undef METAROBO_GET
}

// "params:centroids,arms0,...;world:...;strut:wa,...;floor:...;consts:..." (metarobo::layout())
inline std::string layout_string() {
  std::string s;
  auto list = [&](const char* key, std::initializer_list<const char*> names) {
    s += s.empty() ? "" : ";";
    s += key;
    s += ":";
    bool first = true;
    for (const char* n : names) {
      s += first ? "" : ",";
      s += n;
      first = false;
    }
  };
#define METAROBO_NAME(name) #name,
#define METAROBO_NAME2(id, name) #name,
  list("params", {METAROBO_PARAMS(METAROBO_NAME)});
  list("world", {METAROBO_WORLD(METAROBO_NAME)});
  list("strut", {METAROBO_STRUT(METAROBO_NAME2)});
  list("floor", {METAROBO_FLOOR(METAROBO_NAME2)});
  list("consts", {METAROBO_CONSTS(METAROBO_NAME2)});
#undef METAROBO_NAME
#undef METAROBO_NAME2
  return s;
}

}  // namespace metarobo_layout
