"""The package's structure: the import graph follows the layers, MLflow has one home, no module
reaches into another's private names, functions stay short, and models saved by an older layout
still load.

Layers, lowest first (README, "Layout"): ``errors`` < ``core`` (the math: torch and numpy only) <
the utilities ``config``, ``runs``, ``outputs``, ``tracking`` < ``envs`` < ``learners`` <
``experiments`` < ``cli``. A module imports only from its own layer and the ones below; the
environments use only ``errors`` and ``config`` of the utilities. Imports inside functions count.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "cnfctl"
REPO = PACKAGE.parent

#: Layer of each top-level part of the package (a module or a subpackage).
RANKS = {
    "__init__": 0,
    "errors": 0,
    "core": 1,
    "config": 2,
    "runs": 2,
    "outputs": 2,
    "tracking": 2,
    "envs": 3,
    "learners": 4,
    "experiments": 5,
    "cli": 6,
    "cli_help": 6,
}
#: What each layer may import of the package (besides its own layer's modules).
ALLOWED = {
    "core": {"errors", "core"},
    "envs": {"errors", "config", "core", "envs"},
}
#: Third-party packages the math core may use (besides the standard library).
CORE_THIRD_PARTY = {"torch", "numpy", "numba"}  # numba: the compiled fast path of the flow
#: The longest function allowed [lines].
MAX_FUNCTION_LINES = 80


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


MODULES = modules()


def part(name: str) -> str:
    """``cnfctl.learners.ppo`` -> ``learners``; ``cnfctl`` -> ``__init__``."""
    pieces = name.split(".")
    return pieces[1] if len(pieces) > 1 else "__init__"


def imports(path: Path) -> list[tuple[str, list[str], int]]:
    """``(imported module, imported names, line)`` of every import in ``path``, at any depth."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(a.name, [], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.module, [a.name for a in node.names], node.lineno))
    return found


def package_deps(path: Path) -> list[tuple[str, int]]:
    """The package's modules that ``path`` imports (``from cnfctl.x import y`` names the module
    ``cnfctl.x.y`` when there is one, else ``cnfctl.x``)."""
    deps = []
    for module, names, line in imports(path):
        if module != "cnfctl" and not module.startswith("cnfctl."):
            continue
        subs = [f"{module}.{n}" for n in names if f"{module}.{n}" in MODULES]
        deps += [(s, line) for s in subs] or [(module, line)]
    return deps


def test_every_module_belongs_to_a_layer() -> None:
    assert {part(m) for m in MODULES} <= set(RANKS), sorted({part(m) for m in MODULES} - set(RANKS))


def test_imports_follow_the_layers() -> None:
    bad = []
    for name, path in MODULES.items():
        mine = part(name)
        for dep, line in package_deps(path):
            theirs = part(dep)
            allowed = ALLOWED.get(mine)
            if RANKS[theirs] > RANKS[mine] or (allowed is not None and theirs not in allowed):
                bad.append(f"{path.relative_to(REPO)}:{line} ({mine}) imports {dep} ({theirs})")
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


def test_the_import_graph_has_no_cycle() -> None:
    graph = {
        name: {d for d, _ in package_deps(path) if d in MODULES} for name, path in MODULES.items()
    }
    state: dict[str, int] = {}  # 1: on the stack, 2: done

    def visit(node: str, stack: list[str]) -> list[str] | None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt] if nxt in stack else [node, nxt]
            if nxt not in state and (cycle := visit(nxt, [*stack, nxt])):
                return cycle
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            cycle = visit(start, [start])
            assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_math_core_uses_only_torch_numpy_and_errors() -> None:
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    bad = []
    for name, path in MODULES.items():
        if part(name) != "core":
            continue
        for module, _, line in imports(path):
            top = module.split(".")[0]
            if top != "cnfctl" and top not in stdlib | CORE_THIRD_PARTY:
                bad.append(f"{path.relative_to(REPO)}:{line} imports {module}")
    assert not bad, "\n".join(bad)


def test_only_tracking_talks_to_mlflow() -> None:
    users = {
        str(path.relative_to(REPO))
        for path in MODULES.values()
        for module, _, _ in imports(path)
        if module.split(".")[0] == "mlflow"
    }
    assert users == {"cnfctl/tracking.py"}, users


def test_no_module_uses_another_modules_private_names() -> None:
    bad = []
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text())
        aliases = {}  # local name -> imported package module
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("cnfctl"):
                for a in node.names:
                    if a.name.startswith("_") and a.name != "__version__":
                        bad.append(f"{path.relative_to(REPO)}:{node.lineno} imports {a.name}")
                    if f"{node.module}.{a.name}" in MODULES:
                        aliases[a.asname or a.name] = f"{node.module}.{a.name}"
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.startswith("cnfctl.") and a.asname:
                        aliases[a.asname] = a.name
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in aliases
                and node.attr.startswith("_")
                and aliases[node.value.id] != name
            ):
                bad.append(
                    f"{path.relative_to(REPO)}:{node.lineno} uses {node.value.id}.{node.attr}"
                )
    assert not bad, "\n".join(bad)


def test_no_function_is_longer_than_80_lines() -> None:
    long = []
    for path in MODULES.values():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(REPO)}:{node.lineno} {node.name}: {n} lines")
    assert not long, "\n".join(long)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_a_model_saved_before_the_move_still_loads() -> None:
    """Committed models name their policy class ``cnfctl.policies.CNFPolicy`` (the path before
    the policies moved to cnfctl.learners.policies); they load, and act."""
    import numpy as np

    from cnfctl.experiments.evaluate import load_policy
    from cnfctl.learners.policies import CNFPolicy, custom_objects

    zips = sorted((REPO / "results").glob("**/cnf_ti/seed0/model.zip"))
    if not zips:
        pytest.skip("no committed model.zip")
    assert custom_objects(zips[0]) == {"policy_class": CNFPolicy}
    model = load_policy(zips[0])
    assert isinstance(model.policy, CNFPolicy)
    action, _ = model.predict(np.zeros(12, dtype=np.float32), deterministic=True)
    assert action.shape == (6,) and np.all(np.isfinite(action))
    nn_zips = sorted((REPO / "results").glob("**/nn/seed0/model.zip"))
    if nn_zips:  # SB3's own MlpPolicy: nothing to replace
        assert custom_objects(nn_zips[0]) == {}
        assert load_policy(nn_zips[0]).predict(np.zeros(12, dtype=np.float32))[0].shape == (6,)
