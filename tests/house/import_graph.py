"""The import graph of locodata's own modules, by wing: what the architecture test checks and
what docs/architecture.md draws.

Every ``import`` / ``from ... import`` of a locodata module counts, at module level or inside a
function, so a lazy import cannot hide an arrow; imports under ``if TYPE_CHECKING:`` (which never
run) do not. ``python tests/house/import_graph.py`` prints
the counts; ``--dot FILE`` writes the wing graph in Graphviz form (``dot -Tpng``).
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
#: source folder -> the package it installs as (pyproject.toml's package-dir mapping)
SOURCES = {"locodata": "locodata", "converters": "locodata.converters", "bc": "locodata.bc"}

#: Each wing's floor: a module may import its own wing and wings on lower floors only.
#: Wings on one floor (converters, sim, bc) stay apart.
FLOORS = {
    "errors": 0, "version": 0,
    "format": 1,
    "robots": 2,
    "dataset": 3,
    "compose": 4, "publish": 4,
    "locodata": 5,  # the package's public facade (locodata.open, ...): for users, not the library
    "converters": 6, "sim": 6, "bc": 6,
    "experts": 7,
    "collect": 8,
    "eval": 9,
    "paper": 10,
    "cli": 11,
}
#: The format core: it imports none of the wings around it.
CORE = ("errors", "version", "format", "robots", "dataset", "compose", "publish", "locodata")


def wing_of(module: str) -> str:
    """``locodata.dataset.reader`` -> ``dataset``; ``locodata.bc.deploy.policy`` -> ``bc``."""
    parts = module.split(".")
    if len(parts) == 1:
        return "locodata"
    return "cli" if parts[1] == "__main__" else parts[1]


@dataclass
class Module:
    name: str
    path: Path
    lines: int
    imports: set[str] = field(default_factory=set)  # every locodata module it imports
    inner: int = 0  # imports of locodata modules inside functions
    longest_function: tuple[int, str] = (0, "")


def module_name(path: Path) -> str:
    rel = path.relative_to(REPO)
    parts = [SOURCES[rel.parts[0]], *rel.with_suffix("").parts[1:]]
    name = ".".join(parts)
    return name.removesuffix(".__init__")


def _resolve(name: str, known: set[str]) -> str | None:
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def build() -> dict[str, Module]:
    """Every module of the three source folders with the locodata modules it imports."""
    paths = [p for src in SOURCES for p in sorted((REPO / src).rglob("*.py"))]
    modules = {module_name(p): Module(module_name(p), p, len(p.read_text().splitlines()))
               for p in paths}
    known = set(modules)
    for mod in modules.values():
        tree = ast.parse(mod.path.read_text())
        for node, in_function in _walk(tree, False):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                mod.longest_function = max(mod.longest_function, (length, node.name))
                continue
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                # ``from pkg import sub`` imports the module pkg.sub, ``from pkg import name`` pkg
                targets = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in known
                           else node.module for a in node.names]
            hits = {_resolve(t, known) for t in targets if t.startswith("locodata")}
            hits.discard(None)
            hits.discard(mod.name)
            if hits and in_function:
                mod.inner += 1
            mod.imports |= hits  # type: ignore[arg-type]
    return modules


def _walk(node: ast.AST, in_function: bool):
    for child in ast.iter_child_nodes(node):
        if _type_checking_only(child):
            continue  # ``if TYPE_CHECKING:`` imports never run
        yield child, in_function
        inside = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
        yield from _walk(child, inside)


def _type_checking_only(node: ast.AST) -> bool:
    return (isinstance(node, ast.If) and isinstance(node.test, ast.Name)
            and node.test.id == "TYPE_CHECKING")


def circles(modules: dict[str, Module]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    sys.setrecursionlimit(10_000)

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(modules[v].imports):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1:
                out.append(sorted(scc))

    for v in sorted(modules):
        if v not in index:
            visit(v)
    return out


def bad_arrows(modules: dict[str, Module]) -> list[str]:
    """Imports that point up, sideways between wings of one floor, or at the public facade."""
    out = []
    for mod in modules.values():
        source = wing_of(mod.name)
        for target in sorted(mod.imports):
            wing = wing_of(target)
            if target == "locodata":
                out.append(f"{mod.name} -> locodata (library code imports the defining module)")
            elif wing != source and FLOORS[wing] >= FLOORS[source]:
                out.append(f"{mod.name} -> {target} ({source} on floor {FLOORS[source]},"
                           f" {wing} on floor {FLOORS[wing]})")
    return out


def reexports(modules: dict[str, Module] | None = None) -> list[str]:
    """``from M import name`` in library code where M (not a package's ``__init__``) does not
    define ``name`` but imports it: one name reachable at two addresses."""
    modules = modules if modules is not None else build()
    defined: dict[str, set[str]] = {}
    imported: dict[str, set[str]] = {}
    for mod in modules.values():
        tree = ast.parse(mod.path.read_text())
        own, borrowed = set(), set()
        for node in tree.body:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                own.add(node.name)
            elif isinstance(node, ast.Assign | ast.AnnAssign):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                own |= {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
            elif isinstance(node, ast.ImportFrom):
                borrowed |= {a.asname or a.name for a in node.names}
        defined[mod.name], imported[mod.name] = own, borrowed - own
    out = []
    for mod in modules.values():
        for node in ast.walk(ast.parse(mod.path.read_text())):
            if not (isinstance(node, ast.ImportFrom) and node.module in modules):
                continue
            if modules[node.module].path.name == "__init__.py":
                continue
            for alias in node.names:
                if alias.name in imported[node.module] and alias.name not in defined[node.module]:
                    out.append(f"{mod.name}: {alias.name} from {node.module}, which imports it")
    return out


def wing_edges(modules: dict[str, Module]) -> Counter[tuple[str, str]]:
    """How many module imports go from each wing to each other wing."""
    edges: Counter[tuple[str, str]] = Counter()
    for mod in modules.values():
        for target in mod.imports:
            a, b = wing_of(mod.name), wing_of(target)
            if a != b:
                edges[(a, b)] += 1
    return edges


def dot(modules: dict[str, Module]) -> str:
    """The wing graph in Graphviz form, one box per wing (with its module count)."""
    count = Counter(wing_of(m) for m in modules)
    lines = ["digraph locodata {", "  rankdir=BT; node [shape=box, fontname=Helvetica];"]
    for wing in sorted(count, key=lambda w: (FLOORS[w], w)):
        colour = "lightblue" if wing in CORE else "lightyellow"
        lines.append(f'  "{wing}" [label="{wing}\\n{count[wing]} modules", style=filled,'
                     f' fillcolor={colour}];')
    for (a, b), n in sorted(wing_edges(modules).items()):
        if FLOORS[a] - FLOORS[b] == 1 or b not in ("errors", "version", "format"):
            lines.append(f'  "{a}" -> "{b}" [label="{n}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def summary(modules: dict[str, Module]) -> dict[str, object]:
    """The counts docs/architecture.md reports."""
    longest = max(m.longest_function + (m.name,) for m in modules.values())
    return {
        "modules": len(modules),
        "modules_per_wing": dict(sorted(Counter(wing_of(m) for m in modules).items())),
        "circles": len(circles(modules)),
        "bad_arrows": len(bad_arrows(modules)),
        "reexports": len(reexports(modules)),
        "in_function_imports": sum(m.inner for m in modules.values()),
        "longest_function": f"{longest[2]}.{longest[1]} ({longest[0]} lines)",
        "longest_module": max((m.lines, m.name) for m in modules.values()),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dot", help="write the wing graph (Graphviz) here")
    args = parser.parse_args(argv)
    modules = build()
    for key, value in summary(modules).items():
        print(f"{key}: {value}")
    for scc in circles(modules):
        print("circle:", " <-> ".join(scc))
    for arrow in bad_arrows(modules):
        print("arrow:", arrow)
    for line in reexports(modules):
        print("re-export:", line)
    if args.dot:
        Path(args.dot).write_text(dot(modules))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
