"""The package's import structure: layers import downward only, and no module imports itself back.

Every import counts, those inside functions too, so that a cycle cannot hide behind a local import.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("tether_env", "agents")

#: Layers of ``agents``, lowest first: a module may import its own layer and those below it.
#: The policies (the laws, the gain selector, learned-policy loading), then evaluation, then the
#: training engines and the command lines.
AGENT_LAYERS = (
    ("policies", ("agents.safe_io", "agents.mission_function", "agents.length_rate", "agents.rate_tracking", "agents.gain_selector",
                  "agents.action_map", "agents.obs_stats", "agents.safe_model", "agents.learned", "agents.loading", "agents")),
    ("evaluation", ("agents.evaluation", "agents.optimal", "agents.nmpc")),
    ("engines", ("agents.harness", "agents.tune_classical", "agents.render_cli")),
)


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            rel = p.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = p
    return out


def imports_of(path: Path, name: str, known: set[str]) -> set[str]:
    """The project modules that ``path`` imports anywhere in its body."""
    tree = ast.parse(path.read_text())
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        else:
            continue
        for t in targets:
            # the longest known module that names the target (``from a.b import c`` -> a.b.c if a module)
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    g = {m: imports_of(p, m, known) for m, p in mods.items()}
    # importing a package runs its __init__: a package is not its own submodules' dependency
    return {m: {t for t in deps if not m.startswith(t + ".")} for m, deps in g.items()}


def find_cycle(g: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for t in sorted(g.get(m, ())):
            if state.get(t) == 1:
                return stack[stack.index(t):] + [t]
            if t not in state:
                c = visit(t)
                if c:
                    return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(g):
        if m not in state:
            c = visit(m)
            if c:
                return c
    return None


def layer(mod: str) -> int | None:
    best = None
    for i, (_, prefixes) in enumerate(AGENT_LAYERS):
        for p in prefixes:
            if mod == p or (p != "agents" and mod.startswith(p + ".")):
                best = i
    return best


def test_the_import_graph_has_no_cycle():
    assert find_cycle(graph()) is None, f"import cycle: {' -> '.join(find_cycle(graph()))}"


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_library_imports_nothing_from_agents():
    bad = {m: sorted(t for t in deps if t.split(".")[0] == "agents")
           for m, deps in graph().items() if m.split(".")[0] == "tether_env"}
    assert not {m: d for m, d in bad.items() if d}


def test_agents_layers_import_downward_only():
    g = graph()
    up = []
    for m, deps in g.items():
        lm = layer(m)
        if lm is None:
            continue
        for t in deps:
            lt = layer(t)
            if lt is not None and lt > lm:
                up.append(f"{m} ({AGENT_LAYERS[lm][0]}) imports {t} ({AGENT_LAYERS[lt][0]})")
    assert not up, "\n".join(sorted(up))


def test_every_agents_module_has_a_layer():
    assert not [m for m in modules() if m.startswith("agents") and layer(m) is None]
