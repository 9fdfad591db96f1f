"""The import layering of docs/architecture.md ("Layers"), checked on the source with ``ast`` (no
module is imported):

* the library (every ``metarobo`` module but :mod:`metarobo.cli` and :mod:`metarobo.commands`)
  imports neither ``training`` nor ``envs`` (the applications over it), at module level or inside
  a function;
* no module outside the CLI imports :mod:`metarobo.cli` or :mod:`metarobo.commands`;
* the CLI imports ``training`` and ``envs`` only inside a verb's function (lazily), so
  ``metarobo --help`` and the verbs that do not need them never load them;
* inside the library, a module-level import never points to a higher layer of :data:`LAYERS`
  (foundation < physics < studies < CLI); every module is placed in one;
* the module-level imports inside ``metarobo`` form no cycle. Imports inside a function body
  ("lazy" imports, which run when the function is called) are allowed to point back up and are not
  edges of this graph; neither are imports under ``if TYPE_CHECKING:``.

An edge ``from a.b import c`` goes to the module ``a.b.c`` where that is a module, else to
``a.b``; importing ``a.b.c`` also runs the package ``a.b``'s ``__init__``, but that is not counted
as an edge of the importer (a package's ``__init__`` re-exporting its submodules would otherwise
make every submodule that imports a sibling a cycle).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
APPLICATIONS = ("training", "envs")
CLI = ("metarobo.cli", "metarobo.commands")
#: the layers of the library, lowest first: a module belongs to the entry with its longest prefix
#: (``metarobo`` itself only by its exact name). metarobo.native is the native backend (build,
#: layout, the Verlet run and adjoint, the pair kernels; its C++ in metarobo/csrc).
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foundation", ("metarobo", "metarobo.errors", "metarobo.outputs", "metarobo.config", "metarobo.geometry", "metarobo.kinematics",
                    "metarobo.signals", "metarobo.actuation", "metarobo.dofs", "metarobo.overlap", "metarobo.solvers",
                    "metarobo.options", "metarobo.cluster", "metarobo.shards")),
    ("physics", ("metarobo.effects", "metarobo.native", "metarobo.scene", "metarobo.system", "metarobo.integrate",
                 "metarobo.simulate")),
    ("studies", ("metarobo.paths", "metarobo.optimize", "metarobo.optimize_outputs", "metarobo.search", "metarobo.studies", "metarobo.walker",
                 "metarobo.walker_surrogate", "metarobo.multigait", "metarobo.multigait_report", "metarobo.surrogate", "metarobo.hardware",
                 "metarobo.calibrate", "metarobo.tracking",
                 "metarobo.synthetic_video", "metarobo.fabricate", "metarobo.plot", "metarobo.render", "metarobo.bench", "metarobo.simulation_outputs")),
    ("cli", CLI),
)


@dataclass(frozen=True)
class Import:
    importer: str
    target: str
    line: int
    lazy: bool  # inside a function body


def module_names(root: Path, package: str) -> dict[str, Path]:
    """Dotted name -> file of every module of ``package`` under ``root`` (packages by ``__init__``)."""
    out = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imports_of(name: str, source: str, is_package: bool, known: set[str]) -> list[Import]:
    """Every import statement of module ``name`` (relative ones resolved), with whether it is lazy."""
    found: list[Import] = []

    def resolve(node: ast.ImportFrom) -> str:
        if not node.level:
            return node.module or ""
        base = name.split(".") if is_package else name.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        return ".".join(base + ([node.module] if node.module else []))

    def visit(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                continue
            if isinstance(child, ast.Import):
                found.extend(Import(name, a.name, child.lineno, lazy) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                mod = resolve(child)
                for a in child.names:
                    sub = f"{mod}.{a.name}"
                    found.append(Import(name, sub if sub in known else mod, child.lineno, lazy))
            else:
                visit(child, lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

    visit(ast.parse(source), False)
    return found


def package_imports(root: Path, package: str = "metarobo") -> list[Import]:
    mods = module_names(root, package)
    known = set(mods)
    out = []
    for name, path in mods.items():
        out.extend(imports_of(name, path.read_text(), path.name == "__init__.py", known))
    return out


def _within(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def layering_violations(imports: list[Import]) -> list[str]:
    """The imports that break the rules of the module docstring (cycles apart), one line each."""
    bad = []
    for imp in imports:
        where = f"{imp.importer} (line {imp.line}) imports {imp.target}"
        in_cli = _within(imp.importer, CLI)
        if _within(imp.target, APPLICATIONS):
            if not in_cli:
                bad.append(f"{where}: the library never imports the applications {APPLICATIONS}")
            elif not imp.lazy:
                bad.append(f"{where} at module level: the CLI imports the applications only inside a verb's function")
        if _within(imp.target, CLI) and not in_cli:
            bad.append(f"{where}: only the CLI imports the CLI")
    return bad


def layer_of(module: str, layers=LAYERS) -> int | None:
    """Index of ``module``'s layer (longest matching prefix), None when it is in none."""
    best, depth = None, -1
    for k, (_, prefixes) in enumerate(layers):
        for p in prefixes:
            exact_only = "." not in p
            if (module == p or (not exact_only and module.startswith(p + "."))) and len(p) > depth:
                best, depth = k, len(p)
    return best


def layer_violations(graph: dict[str, set[str]], layers=LAYERS) -> list[str]:
    """Module-level imports that point to a higher layer, and modules placed in no layer."""
    bad = []
    for a in sorted(graph):
        la = layer_of(a, layers)
        if la is None:
            bad.append(f"{a} is in no layer: add it to LAYERS in tests/test_layering.py (and to docs/architecture.md)")
            continue
        for b in sorted(graph[a]):
            lb = layer_of(b, layers)
            if lb is not None and lb > la:
                bad.append(f"{a} ({layers[la][0]}) imports {b} ({layers[lb][0]}) at module level: a lower layer never imports a higher one")
    return bad


def module_graph(imports: list[Import], package: str = "metarobo") -> dict[str, set[str]]:
    """Module-level (non-lazy) import edges between modules of ``package``."""
    graph: dict[str, set[str]] = {}
    for imp in imports:
        graph.setdefault(imp.importer, set())
        if not imp.lazy and _within(imp.target, (package,)) and imp.target != imp.importer:
            graph[imp.importer].add(imp.target)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The non-trivial strongly connected components of ``graph`` (Tarjan), each sorted; a module
    importing itself counts too."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def strongconnect(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph.get(v, ()):
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    return sorted(cycles)


# ---------------------------------------------------------------------------- the real tree
def test_library_never_imports_applications_or_the_cli():
    imports = package_imports(ROOT)
    assert len({i.importer for i in imports}) > 40  # the whole package was read
    assert layering_violations(imports) == []


def test_no_import_cycle_inside_metarobo():
    assert find_cycles(module_graph(package_imports(ROOT))) == []


def test_library_layers_point_down():
    assert layer_violations(module_graph(package_imports(ROOT))) == []


def test_applications_import_the_library_and_not_the_cli():
    """training/ and envs/ sit on the library; neither reaches into the CLI."""
    for app in APPLICATIONS:
        mods = module_names(ROOT, app)
        known = set(mods) | set(module_names(ROOT, "metarobo"))
        for name, path in mods.items():
            for imp in imports_of(name, path.read_text(), path.name == "__init__.py", known):
                assert not _within(imp.target, CLI), f"{name} (line {imp.line}) imports {imp.target}"


# ---------------------------------------------------------------------------- the checker itself
def test_find_cycles_on_a_synthetic_graph():
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert find_cycles({"a": {"a"}}) == [["a"]]
    assert find_cycles({"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"c"}}) == [["a", "b"], ["c", "d"]]


def _fake_tree(tmp_path: Path, files: dict[str, str]) -> list[Import]:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return package_imports(tmp_path)


def test_checker_catches_real_violations(tmp_path):
    imports = _fake_tree(tmp_path, {
        "metarobo/__init__.py": "",
        "metarobo/geometry.py": "import numpy\n",
        "metarobo/scene.py": "from metarobo.geometry import Design\nfrom . import optimize\n",
        "metarobo/optimize.py": "from metarobo.scene import Scene\n\ndef f():\n    from training.dataset import x\n",
        "metarobo/plot.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from metarobo.cli import main\nimport envs.walker\n",
        "metarobo/paths.py": "def g():\n    from metarobo.commands import optimize\n",
        "metarobo/cli.py": "def main():\n    from training.policy import train\n",
        "metarobo/commands/__init__.py": "",
        "metarobo/commands/bench.py": "from envs.bench import bench_env\n",
    })
    bad = layering_violations(imports)
    assert any(b.startswith("metarobo.optimize (line 4) imports training.dataset: the library") for b in bad)  # lazy counts too
    assert any(b.startswith("metarobo.plot (line 4) imports envs.walker") for b in bad)
    assert any(b.startswith("metarobo.paths (line 2) imports metarobo.commands: only the CLI") for b in bad)
    assert any(b.startswith("metarobo.commands.bench (line 1) imports envs.bench at module level") for b in bad)
    assert not any("metarobo.cli (" in b for b in bad)  # the CLI's lazy import of training is allowed
    assert not any("metarobo.plot (line 3)" in b for b in bad)  # TYPE_CHECKING imports do not run
    assert len(bad) == 4
    graph = module_graph(imports)
    assert graph["metarobo.scene"] == {"metarobo.geometry", "metarobo.optimize"}  # 'from . import optimize' resolved to the module
    assert find_cycles(graph) == [["metarobo.optimize", "metarobo.scene"]]


def test_layer_check_on_a_synthetic_graph():
    layers = (("low", ("metarobo", "metarobo.geometry")), ("high", ("metarobo.optimize",)))
    assert layer_of("metarobo", layers) == 0 and layer_of("metarobo.optimize.sub", layers) == 1
    assert layer_of("metarobo.other", layers) is None  # 'metarobo' covers only the package itself
    graph = {"metarobo.geometry": {"metarobo.optimize"}, "metarobo.optimize": {"metarobo.geometry"}, "metarobo.new": set()}
    bad = layer_violations(graph, layers)
    assert bad[0].startswith("metarobo.geometry (low) imports metarobo.optimize (high)")
    assert bad[1].startswith("metarobo.new is in no layer") and len(bad) == 2


def test_lazy_imports_do_not_close_cycles(tmp_path):
    imports = _fake_tree(tmp_path, {
        "metarobo/__init__.py": "",
        "metarobo/a.py": "import metarobo.b\n",
        "metarobo/b.py": "def f():\n    import metarobo.a\n",
    })
    assert find_cycles(module_graph(imports)) == []
