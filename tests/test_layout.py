"""The house: the import graph has no cycle, the simulator imports cheaply, modules stay short."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sbi_manifold", "simulators")


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            parts = f.relative_to(ROOT).with_suffix("").parts
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return mods


def _imports(path: Path, mods: dict[str, Path]) -> set[str]:
    """Project modules that ``path`` imports anywhere (module level or inside a function)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                name = f"{node.module}.{alias.name}"
                out.add(name if name in mods else node.module)
        elif isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
    return {m for m in out if m in mods}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_the_import_graph_has_no_cycle():
    mods = _modules()
    # importing a module runs its parent packages' __init__: those edges are not dependencies
    graph = {
        m: {d for d in _imports(f, mods) if d != m and not m.startswith(d + ".")}
        for m, f in mods.items()
    }
    assert _cycles(graph) == []
    # the check itself finds a cycle where there is one
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c"]]


def test_sbi_manifold_knows_nothing_of_grasping():
    mods = _modules()
    for name, path in mods.items():
        if name.startswith("sbi_manifold"):
            assert not any(d.startswith("simulators") for d in _imports(path, mods)), name


def test_importing_the_simulator_loads_neither_network_training_nor_planning():
    code = (
        "import sys\n"
        "from simulators.grasping import GraspSimulator\n"
        "heavy = [m for m in sys.modules if m.startswith(('simulators.grasping.model',"
        " 'simulators.grasping.planning', 'simulators.grasping.evaluate', 'sbi.'))]\n"
        "print(sorted(heavy))\n"
        "from simulators.grasping import GraspPlanner\n"
        "print('simulators.grasping.planning' in sys.modules, GraspPlanner.__name__)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout.split("\n")
    assert out[0] == "[]"
    assert out[1] == "True GraspPlanner"


def test_every_name_in_all_exists():
    import importlib

    missing = []
    for name in sorted(_modules()):
        if name.endswith("__main__"):
            continue
        module = importlib.import_module(name)
        missing += [f"{name}.{n}" for n in getattr(module, "__all__", ()) if not hasattr(module, n)]
    assert missing == []


def test_every_module_of_the_library_and_the_simulators_is_under_400_lines():
    long = {
        str(path.relative_to(ROOT)): n
        for pkg in PACKAGES
        for path in (ROOT / pkg).rglob("*.py")
        if (n := len(path.read_text().splitlines())) > 400
    }
    assert long == {}
