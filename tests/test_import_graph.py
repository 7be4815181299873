"""The import graph runs one way (DESIGN §2), imports inside functions included.

Every ``import`` and ``from … import`` in ``haco_bench/`` and ``haco_policy/`` is read
statically (ast, so nothing is executed and an import hidden in a function body counts
the same as one at the top). Modules are grouped into layers; an edge between two groups
must go down the layer order, and no cycle may join groups.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("haco_bench", "haco_policy")

# haco_bench groups by layer, bottom first (a group may import only lower layers).
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "kernels", "paths"),
    ("parallel",),
    ("sim",),
    ("spaces",),
    ("sensing", "control", "data"),
    ("tasks",),
    ("registration",),
    ("haco_bench",),  # the package root: pins kernels, registers the envs
    ("envs",),
    ("dm_env_adapter", "expert", "serving"),  # serving: the protocol and the client
    ("policies", "provenance"),
    ("collect", "eval"),
    ("serving.server",),  # haco-bench serve: loads a spec as evaluate does
    ("demo",),
    ("reproduce",),  # haco-bench reproduce: collect, train (by name), evaluate, leaderboard
    ("cli",),
    ("haco_policy",),
)
RANK = {group: i for i, layer in enumerate(LAYERS) for group in layer}
# Modules in another layer than the rest of their package: a group of their own.
OWN_GROUP = ("serving.server",)
# What haco_policy may use of haco_bench: its public contract.
POLICY_CONTRACT = {"spaces", "data", "errors", "policies"}


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(root: Path = ROOT) -> list[tuple[str, str, str]]:
    """(importer module, imported module, "file:line") for every import in the packages."""
    files = {module_name(p, root): p for pkg in PACKAGES for p in (root / pkg).rglob("*.py")}
    out = []
    for mod, path in sorted(files.items()):
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            where = f"{path.relative_to(root)}:{getattr(node, 'lineno', 0)}"
            if isinstance(node, ast.Import):
                out += [(mod, a.name, where) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                for a in node.names:  # `from pkg import module` imports pkg.module
                    sub = f"{target}.{a.name}"
                    out.append((mod, sub if sub in files else target, where))
    return out


def group(module: str) -> str | None:
    """The layer group of a module of ours (None for third-party modules)."""
    head, _, rest = module.partition(".")
    if head == "haco_policy":
        return "haco_policy"
    if head != "haco_bench":
        return None
    own = [g for g in OWN_GROUP if rest == g or rest.startswith(g + ".")]
    return own[0] if own else rest.partition(".")[0] or "haco_bench"


def violations(edges: list[tuple[str, str, str]]) -> list[str]:
    """Every edge that breaks the layering or the contract, and every cycle between groups."""
    bad, graph = [], {}
    for src, dst, where in edges:
        a, b = group(src), group(dst)
        if a is None or b is None or a == b:
            continue
        graph.setdefault(a, set()).add(b)
        if a == "haco_policy":
            if b not in POLICY_CONTRACT:
                bad.append(
                    f"{where}: haco_policy imports {dst} (contract: {sorted(POLICY_CONTRACT)})"
                )
        elif b == "haco_policy":
            bad.append(
                f"{where}: {src} imports {dst} (haco_bench reaches haco_policy by entry points only)"
            )
        elif a not in RANK or b not in RANK:
            bad.append(f"{where}: {src} -> {dst}: group {a if a not in RANK else b!r} has no layer")
        elif RANK[b] >= RANK[a]:
            bad.append(f"{where}: {src} imports {dst} ({a} may not import {b})")
    bad += [f"cycle between groups: {' -> '.join(c)}" for c in cycles(graph)]
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle through each strongly connected component of more than one group."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp) + [sorted(comp)[0]])

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_packages_import_one_way():
    bad = violations(imports())
    assert not bad, "\n".join(bad)


def test_every_haco_bench_group_has_a_layer():
    groups = {group(m) for m, _, _ in imports()} - {None}
    assert groups <= set(RANK), sorted(groups - set(RANK))


@pytest.mark.parametrize(
    ("src", "dst", "message"),
    [
        ("haco_bench.collect.runner", "haco_bench.cli", "collect may not import cli"),
        ("haco_bench.eval.episode", "haco_bench.expert.operator", None),  # allowed: down
        ("haco_bench.expert.takeover", "haco_bench.eval.episode", "expert may not import eval"),
        (
            "haco_bench.tasks.unscrew_cap",
            "haco_bench.expert.motions",
            "tasks may not import expert",
        ),
        ("haco_bench.sim.poses", "haco_bench.expert.motions", "sim may not import expert"),
        ("haco_bench.eval.runner", "haco_policy", "entry points only"),
        ("haco_policy.api", "haco_bench.expert", "haco_policy imports haco_bench.expert"),
        ("haco_policy.haco.inputs", "haco_bench.sim.constants", "haco_policy imports"),
        ("haco_bench.policies", "haco_bench.serving.client", None),  # allowed: the client
        ("haco_bench.serving.client", "haco_bench.policies", "serving may not import policies"),
        ("haco_bench.serving.server", "haco_bench.eval.runner", None),  # the server sits above
        ("haco_bench.eval.runner", "haco_bench.serving.server", "may not import serving.server"),
    ],
)
def test_the_check_names_a_forbidden_edge(src, dst, message):
    bad = violations([(src, dst, "x.py:1")])
    if message is None:
        assert bad == []
    else:
        assert any(message in b for b in bad), bad


def test_the_check_finds_a_cycle_hidden_in_a_function(tmp_path):
    """A cycle made by an import inside a function body, as today's tree had (cli <->
    collect): both edges are read, and the cycle is reported."""
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "haco_bench" / "cli.py").write_text("import haco_bench.collect\n")
    (tmp_path / "haco_bench" / "collect.py").write_text(
        "def f():\n    from haco_bench.cli import main\n"
    )
    edges = imports(tmp_path)
    assert ("haco_bench.collect", "haco_bench.cli", "haco_bench/collect.py:2") in edges
    bad = violations(edges)
    assert "cycle between groups: cli -> collect -> cli" in bad
    assert any("collect may not import cli" in b for b in bad)
