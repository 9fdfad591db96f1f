// The native operators' parameter layout, generated from the effect registry (effects.h): each effect's
// header lists its slots (METAROBO_<ID>_SLOTS), and the lists below concatenate them in registry order.
// The enums and pointer structs are generated from them, and metarobo::layout() exports the names (and
// which effect declares each), which metarobo/native/layout.py reads at load time to assemble the tensors
// by name from what the effects declare (Term.native_params). Nothing here names a slot.
#pragma once

#include <initializer_list>
#include <string>

#include "effects.h"

// the slot lists over the registry: params (batch-last parameter tensors of verlet_run / verlet_adjoint;
// empty: absent), world (struts, gravity, floor: [] without any), consts (float64 constants)
#define METAROBO_EFFECT_PARAMS(id, E, X) METAROBO_##id##_SLOTS(X, METAROBO_NONE, METAROBO_NONE, METAROBO_NONE)
#define METAROBO_EFFECT_WORLD(id, E, X) METAROBO_##id##_SLOTS(METAROBO_NONE, X, METAROBO_NONE, METAROBO_NONE)
#define METAROBO_EFFECT_CONSTS(id, E, X) METAROBO_##id##_SLOTS(METAROBO_NONE, METAROBO_NONE, METAROBO_NONE, X)
#define METAROBO_PARAMS(X) METAROBO_EFFECTS(METAROBO_EFFECT_PARAMS, X)
#define METAROBO_WORLD(X) METAROBO_EFFECTS(METAROBO_EFFECT_WORLD, X)
#define METAROBO_CONSTS(X) METAROBO_EFFECTS(METAROBO_EFFECT_CONSTS, X)

namespace metarobo_layout {

#define METAROBO_ENUM(name) P_##name,
enum Param { METAROBO_PARAMS(METAROBO_ENUM) kParams };
#undef METAROBO_ENUM
#define METAROBO_ENUM(name) W_##name,
enum WorldSlot { METAROBO_WORLD(METAROBO_ENUM) kWorld };
#undef METAROBO_ENUM
#define METAROBO_ENUM(id, name) id,
enum Const { METAROBO_CONSTS(METAROBO_ENUM) kConsts };
#undef METAROBO_ENUM

// the parameter (world) tensors' data, by name: const T (the parameters) or T (their cotangents)
template <typename P>
struct ParamPtrs {
#define METAROBO_FIELD(name) P* name;
  METAROBO_PARAMS(METAROBO_FIELD)
};
template <typename P>
struct WorldPtrs {
  METAROBO_WORLD(METAROBO_FIELD)
#undef METAROBO_FIELD
};

template <typename P, typename Get>
ParamPtrs<P> param_ptrs(Get&& get) {
#define METAROBO_GET(name) get(P_##name),
  return {METAROBO_PARAMS(METAROBO_GET)};
#undef METAROBO_GET
}
template <typename P, typename Get>
WorldPtrs<P> world_ptrs(Get&& get) {
#define METAROBO_GET(name) get(W_##name),
  return {METAROBO_WORLD(METAROBO_GET)};
#undef METAROBO_GET
}

// the constants by name
struct Consts {
#define METAROBO_FIELD(id, name) double name;
  METAROBO_CONSTS(METAROBO_FIELD)
#undef METAROBO_FIELD
};
inline Consts consts_of(const double* c) {
#define METAROBO_GET(id, name) c[id],
  return {METAROBO_CONSTS(METAROBO_GET)};
#undef METAROBO_GET
}

// "params:centroids,arms0,...;world:...;strut:wa,...;floor:...;consts:...;effects:system=centroids|arms0|m,..."
// (metarobo::layout()): the groups, a row list per stacked world slot (named after its effect), and
// every registered effect with the slots it declares (rows as slot.row)
inline std::string layout_string() {
  std::string s, effects;
  // the names joined by sep, each after prefix
  auto joined = [](std::initializer_list<const char*> names, const char* sep, const std::string& prefix) {
    std::string out;
    for (const char* n : names) out += (out.empty() ? "" : sep) + prefix + n;
    return out;
  };
  auto list = [&](const char* key, std::initializer_list<const char*> names) {
    s += (s.empty() ? "" : ";") + std::string(key) + ":" + joined(names, ",", "");
  };
  auto effect = [&](const char* key, std::initializer_list<const char*> names, std::initializer_list<const char*> rows) {
    const std::string slots = joined(names, "|", ""), stacked = joined(rows, "|", std::string(key) + ".");
    effects += (effects.empty() ? "" : ",") + std::string(key) + "=" + slots + (slots.empty() || stacked.empty() ? "" : "|") + stacked;
  };
#define METAROBO_NAME(name) #name,
#define METAROBO_NAME2(id, name) #name,
#define METAROBO_STACKED(id, E, X)                                                                            \
  if (std::initializer_list<const char*>{METAROBO_##id##_SLOTS(METAROBO_NONE, METAROBO_NONE, METAROBO_NAME2, \
                                                               METAROBO_NONE) nullptr}.size() > 1)           \
    list(E::name, {METAROBO_##id##_SLOTS(METAROBO_NONE, METAROBO_NONE, METAROBO_NAME2, METAROBO_NONE)});
#define METAROBO_DECLARED(id, E, X) \
  effect(E::name, {METAROBO_##id##_SLOTS(METAROBO_NAME, METAROBO_NAME, METAROBO_NONE, METAROBO_NAME2)},        \
         {METAROBO_##id##_SLOTS(METAROBO_NONE, METAROBO_NONE, METAROBO_NAME2, METAROBO_NONE)});
  list("params", {METAROBO_PARAMS(METAROBO_NAME)});
  list("world", {METAROBO_WORLD(METAROBO_NAME)});
  METAROBO_EFFECTS(METAROBO_STACKED, )
  list("consts", {METAROBO_CONSTS(METAROBO_NAME2)});
  METAROBO_EFFECTS(METAROBO_DECLARED, )
  s += ";effects:" + effects;
#undef METAROBO_NAME
#undef METAROBO_NAME2
#undef METAROBO_STACKED
#undef METAROBO_DECLARED
  return s;
}

}  // namespace metarobo_layout
