"""The native operators' parameter layout, read from C++ and filled by name from what the effects declare.

The layout is defined once, in C++: each native effect's header lists its slots and ``csrc/effects.h``
registers the effects; ``csrc/layout.h`` concatenates their lists into ordered slot names for the
batch-last parameter tensors (``params``), the world (``world``: struts, gravity, floor), the rows of
each stacked world slot (one group per stacked slot, named after it: ``strut``, ``floor``) and the
float64 constants (``consts``), plus which registered effect declares which slots (``effects``).
``metarobo::layout()`` exports them and :func:`names` / :func:`effects` read them once the library is
loaded; nothing on the Python side repeats the list.

Every provider declares its native parameters through one method, ``native_params(system)``, which
returns a dict from slot name to a batch-first tensor ``(1 or B, *shape)`` (or a float for a constant;
``name.row`` for a row of a stacked slot). Providers are the effect terms
(:meth:`metarobo.effects.base.Term.native_params`), the DOF map (masses, struts) and the system's
geometry (:func:`_system_params`). :func:`assemble` lays the declarations out as the operators read
them (designs last, contiguous, still differentiable) and refuses a name the C++ layout lacks or a
slot declared twice; the operators check every tensor's shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["Assembled", "LayoutMismatch", "assemble", "batch_last", "check", "declarations", "effects", "has_native_params", "names",
           "stacked"]

_names: dict[str, list[str]] | None = None
_effects: dict[str, list[str]] | None = None
#: slots the Python side fills itself (run-time inputs), which the C++ layout must have
_RUN_TIME = {"world": ["strut_index", "strut_signals"]}
#: the groups of metarobo::layout() that are not the rows of a stacked world slot
_GROUPS = ("params", "world", "consts", "effects")


class LayoutMismatch(Exception):
    """The C++ layout and the Python declarations disagree (a programming error, never a fallback)."""


def _load() -> None:
    if _names is None:
        from metarobo.native import build

        if not build.available():
            raise RuntimeError(f"the native library is unavailable: {build.failure()}")


def names() -> dict[str, list[str]]:
    """The C++ layout: ``{"params": [...], "world": [...], "consts": [...], <stacked slot>: [rows]...}``
    (loads the library on first use)."""
    _load()
    assert _names is not None
    return _names


def stacked() -> list[str]:
    """The stacked world slots (``strut``, ``floor``): each a stack of named rows."""
    return [g for g in names() if g not in _GROUPS]


def effects() -> dict[str, list[str]]:
    """The registered C++ effects (``csrc/effects.h``), in order, each with the slots its header declares
    (rows of a stacked slot as ``slot.row``)."""
    _load()
    assert _effects is not None
    return _effects


def check() -> None:
    """Read the loaded library's layout and assert it has what the Python side relies on: the groups,
    the run-time slots, a world slot for every row group, and effects declaring exactly the slots."""
    global _names, _effects
    text = torch.ops.metarobo.layout()
    parsed = {}
    for part in text.split(";"):
        key, _, rest = part.partition(":")
        parsed[key] = rest.split(",") if rest else []
    missing = [g for g in _GROUPS if g not in parsed]
    if missing:
        raise LayoutMismatch(f"metarobo::layout() has groups {sorted(parsed)}, the Python side expects {list(_GROUPS)} among them")
    registry = {}
    for entry in parsed.pop("effects"):
        name, _, slots = entry.partition("=")
        registry[name] = slots.split("|") if slots else []
    rows = [g for g in parsed if g not in _GROUPS]
    every = [*parsed["params"], *parsed["world"], *parsed["consts"], *(f"{g}.{r}" for g in rows for r in parsed[g])]
    declared = [s for slots in registry.values() for s in slots]
    if sorted(declared) != sorted(every):
        raise LayoutMismatch(f"the C++ effects declare {sorted(declared)}, the layout has {sorted(every)}")
    for group, slots in _RUN_TIME.items():
        missing = [s for s in slots if s not in parsed[group]]
        if missing:
            raise LayoutMismatch(f"the C++ {group} layout lacks {missing}, which metarobo.native.verlet fills")
    if parsed["world"][:1] != ["strut_index"]:
        raise LayoutMismatch("the C++ world layout must start with strut_index (the only slot not cut by design)")
    for group in rows:
        if group not in parsed["world"] or not parsed[group]:
            raise LayoutMismatch(f"the C++ world layout has no stacked slot {group!r} with rows")
    _names, _effects = parsed, registry


def batch_last(x: torch.Tensor, batch: int) -> torch.Tensor:
    """``x`` (1 or batch, *shape) broadcast to ``batch`` and laid out as (*shape, batch), contiguous."""
    return x.expand(batch, *x.shape[1:]).movedim(0, -1).contiguous()


def has_native_params(obj) -> bool:
    """Whether a term implements ``native_params`` (the native backend then covers it)."""
    from metarobo.effects.base import Term

    return type(obj).native_params is not Term.native_params


def _system_params(system) -> dict:
    """The system's own slots: reference centroids and arms, and the masses of the integrated
    coordinates (strut angles at rest: their time-varying mass is the world's, csrc/strut.h)."""
    dofs = system.dofs
    m = dofs.mass_z(dofs.signal_values(system.corners.new_zeros(()), 1)) if dofs.struts else dofs.m_free
    return {"centroids": system.centroids, "arms0": system.arms0, "m": m[:, : dofs.n_z], **dofs.native_params()}


def declarations(system) -> dict[str, tuple[str, object]]:
    """Every declared slot of ``system``: name -> (provider, value). Raises :class:`LayoutMismatch`
    for a slot declared twice."""
    out: dict[str, tuple[str, object]] = {}
    providers = [("system", _system_params(system))]
    providers += [(f"effect {t.name!r}", t.native_params(system)) for t in system.terms if has_native_params(t)]
    for who, decl in providers:
        for name, value in decl.items():
            if name in out:
                raise LayoutMismatch(f"native parameter {name!r} is declared by {out[name][0]} and by {who}")
            out[name] = (who, value)
    return out


@dataclass
class Assembled:
    """The operators' inputs: ``params`` (kParams batch-last tensors, empty where absent), ``world``
    ([] or the kWorld world tensors, ``strut_signals`` left to the caller as None) and ``consts``
    (float64, kConsts)."""

    params: list[torch.Tensor]
    world: list
    consts: torch.Tensor


def assemble(system, batch: int) -> Assembled:
    """Lay out ``system``'s declarations as the C++ layout orders them, for ``batch`` designs."""
    layout = names()
    decl = declarations(system)
    known = set(layout["params"]) | set(layout["world"]) | set(layout["consts"])
    known |= {f"{s}.{row}" for s in stacked() for row in layout[s]}
    unknown = sorted(n for n in decl if n not in known)
    if unknown:
        raise LayoutMismatch(f"native parameters {unknown} (declared by {sorted({decl[n][0] for n in unknown})}) are not in the "
                             "C++ layout (csrc/effects.h and the effects' headers)")
    empty = system.corners.new_zeros(0)
    params = [batch_last(decl[n][1], batch) if n in decl else empty for n in layout["params"]]
    world: list = []
    stacks = {s: [f"{s}.{row}" for row in layout[s]] for s in stacked()}
    has_world = any(n in decl for rows in stacks.values() for n in rows) or any(
        n in decl for n in layout["world"] if n not in ("strut_index", "strut_damping"))
    if has_world:
        for n in layout["world"]:
            if n == "strut_index":
                world.append(decl[n][1] if n in decl else torch.zeros(0, 4, dtype=torch.int64))
            elif n == "strut_signals":
                world.append(None)
            elif n in stacks:
                rows = [decl[r][1] if r in decl else None for r in stacks[n]]
                if all(r is None for r in rows):
                    world.append(empty)
                    continue
                ref = next(r for r in rows if r is not None)
                full = torch.stack(torch.broadcast_tensors(*[r if r is not None else torch.zeros_like(ref) for r in rows]), -1)
                world.append(batch_last(full, batch))
            else:
                world.append(batch_last(decl[n][1], batch) if n in decl else empty)
    consts = torch.tensor([float(decl[n][1]) if n in decl else 0.0 for n in layout["consts"]], dtype=torch.float64)
    return Assembled(params, world, consts)
