"""The product's import graph: no cycle (function-level imports included), one direction.

Every ``import`` and ``from … import`` statement of every module under ``trms_rt/`` is read
with ``ast`` (wherever it stands: top level, function, try block), resolved to a module of the
package, and the graph is searched for a cycle. The controller side never imports the emulator,
and nothing installed imports the repository's ``hil/`` or ``tests/``.
"""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[2] / "trms_rt"


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    modules = {module_name(p): p for p in PKG.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in modules.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: resolve against this module's package
                    pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = ".".join(pkg[: len(pkg) - node.level + 1] + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            for t in targets:
                while t and t not in modules:  # `import trms_rt.x.y` names the deepest module that exists
                    t = t.rpartition(".")[0]
                if t and t != mod and t.startswith("trms_rt"):
                    graph[mod].add(t)
    return graph


def external_imports() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for path in PKG.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom) and not node.level
                else []
            )
            for n in names:
                out.setdefault(n.split(".")[0], set()).add(module_name(path))
    return out


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state and (c := visit(n)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (c := visit(m)):
            return c
    return None


def test_the_graph_is_read():
    g = import_graph()
    assert "trms_rt.cli.fieldbus" in g and "trms_rt.cli.common" in g["trms_rt.cli.fieldbus"]
    assert "trms_rt.emulator.node" in g["trms_rt.cli.fieldbus"]  # a function-level import is seen


def test_no_import_cycle_anywhere_in_the_product():
    assert find_cycle(import_graph()) is None, " → ".join(find_cycle(import_graph()) or [])


def test_a_cycle_would_be_found():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}
    assert find_cycle(g) == ["a", "b", "c", "a"]


def test_the_controller_side_never_imports_the_emulator():
    g = import_graph()
    controller = [m for m in g if not m.startswith(("trms_rt.emulator", "trms_rt.cli"))]
    offenders = {m: sorted(t for t in g[m] if t.startswith("trms_rt.emulator")) for m in controller}
    assert not {m: t for m, t in offenders.items() if t}


def test_nothing_installed_imports_the_repository_tooling():
    ext = external_imports()
    assert "hil" not in ext and "tests" not in ext and "bench" not in ext, {
        k: ext[k] for k in ("hil", "tests", "bench") if k in ext
    }


# The layers, bottom first: a package imports only from its own layer and those below. A module at the
# top of trms_rt/ is a package of one ("__init__" is trms_rt/__init__.py). docs/architecture.md draws this.
LAYERS = [
    {"errors", "_version", "__init__"},  # __init__ loads its public names lazily (importlib), unseen here
    {"config", "newfile", "signals"},
    {"protocol", "control"},
    {"sim"},
    {"backends", "logs"},
    {"runtime"},
    {"planning"},
    {"offline", "service", "api"},
    {"emulator"},
    {"cli"},
    {"__main__"},
]


def package_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def package_graph() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for mod, targets in import_graph().items():
        src = package_of(mod)
        out.setdefault(src, set())
        out[src] |= {package_of(t) for t in targets} - {src}
    return out


def test_every_package_has_a_layer_and_imports_only_downwards():
    layer = {pkg: k for k, pkgs in enumerate(LAYERS) for pkg in pkgs}
    graph = package_graph()
    assert set(graph) <= set(layer), f"packages without a layer: {sorted(set(graph) - set(layer))}"
    upward = {f"{src} → {dst}" for src, dsts in graph.items() for dst in dsts if layer[dst] > layer[src]}
    assert not upward, upward
    assert find_cycle(graph) is None, " → ".join(find_cycle(graph) or [])


def test_a_package_cycle_would_be_found():
    assert find_cycle({"control": {"sim"}, "sim": {"control"}}) == ["control", "sim", "control"]


def test_the_public_api_names_what_it_exports_and_runs():
    import trms_rt

    assert set(trms_rt.__all__) == {"__version__", *trms_rt._API}
    for name in trms_rt.__all__:
        assert getattr(trms_rt, name) is not None, name
    import dataclasses

    cfg = trms_rt.load_config(str(PKG / "data" / "trms.yaml"))
    short = dataclasses.replace(cfg, trial=dataclasses.replace(cfg.trial, duration_s=2.0, step_bounds=()))
    results = trms_rt.run_trials(short, 2, seed=3)
    assert [r.as_dict()["trial"] for r in results] == [1, 2]
