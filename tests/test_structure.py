"""The package's structure: the import graph follows the layers, MLflow has one home, no module
reaches into another's private names, functions stay short, models saved by an older layout
still load, and a bad training config is refused before torch or SB3 is imported.

Layers, lowest first (README, "Layout"): ``errors`` < ``core`` (the math: torch and numpy only) <
the utilities ``config``, ``runs``, ``outputs``, ``tracking`` < ``envs`` < ``learners`` <
``experiments`` < ``cli``. A module imports only from its own layer and the ones below; the
environments use only ``errors`` and ``config`` of the utilities. Imports inside functions count.
"""

from __future__ import annotations

import ast
import json
import subprocess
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
    "schema": 2,
    "runs": 2,
    "config_diff": 2,
    "rng": 2,
    "trust": 2,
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
    "envs": {"errors", "config", "schema", "core", "envs"},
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
    """``cnfctl.learners.ppo.ppo`` -> ``learners``; ``cnfctl`` -> ``__init__``."""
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
    assert_no_cycle(graph)


@pytest.mark.parametrize("folder", ["bench", "scripts"])
def test_bench_and_scripts_import_each_other_without_a_cycle(folder: str) -> None:
    """bench/ and scripts/ are no packages: their files import each other by bare name
    (``import faultkit``); those imports have no cycle either."""
    files = {p.stem: p for p in sorted((REPO / folder).glob("*.py"))}
    assert files, f"no {folder}/*.py"
    graph = {
        name: {m.split(".")[0] for m, _, _ in imports(path)} & set(files) - {name}
        for name, path in files.items()
    }
    assert_no_cycle(graph)


def test_the_cycle_check_names_the_cycle() -> None:
    """As bench/faults.py and bench/faults_last.py once did: importing each other fails."""
    graph = {"faults": {"faultkit", "faults_last"}, "faults_last": {"faults"}, "faultkit": set()}
    with pytest.raises(AssertionError, match="faults -> faults_last -> faults"):
        assert_no_cycle(graph)
    assert_no_cycle({**graph, "faults_last": {"faultkit"}})


def assert_no_cycle(graph: dict[str, set[str]]) -> None:
    """Fail naming the first import cycle of ``graph`` (module -> the modules it imports)."""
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


#: The training path: launching runs (``cnfctl train``, the jobs) and the learners.
TRAINING = ("cnfctl.experiments.launch", "cnfctl.learners")
#: What the training path does not import: Table I (``cnfctl eval-offsets``, with eval-heldout
#: beside it) and the inspection of runs, ``cnfctl play`` among them (docs/experiments.md,
#: "Training runs").
NOT_FOR_TRAINING = ("cnfctl.experiments.evaluation", "cnfctl.experiments.inspection")


def within(name: str, prefixes: tuple[str, ...]) -> bool:
    """Is module ``name`` one of ``prefixes`` or inside one of them?"""
    return any(name == p or name.startswith(f"{p}.") for p in prefixes)


def import_chains(starts: list[str]) -> dict[str, list[str]]:
    """Every module of the package that importing ``starts`` loads (at any depth, imports inside
    functions too, and the package ``__init__`` of each module loaded), with a chain of imports
    from a start to it."""
    chains = {s: [s] for s in starts}
    todo = list(starts)
    while todo:
        name = todo.pop(0)
        pieces = name.split(".")
        parents = [".".join(pieces[:i]) for i in range(1, len(pieces))]
        for dep in [*(d for d, _ in package_deps(MODULES[name])), *parents]:
            if dep in MODULES and dep not in chains:
                chains[dep] = [*chains[name], dep]
                todo.append(dep)
    return chains


def test_training_does_not_import_table_i_or_play() -> None:
    """Training draws its rollout.gif (cnfctl/experiments/launch/artifacts.py) with the episode
    runner of cnfctl/learners/heldout.py, its learning curve and frames with
    cnfctl/experiments/drawing/: nothing on its path loads Table I, play or the rest of
    inspection/."""
    chains = import_chains([m for m in MODULES if within(m, TRAINING)])
    bad = [" -> ".join(c) for m, c in sorted(chains.items()) if within(m, NOT_FOR_TRAINING)]
    assert not bad, "the training path imports Table I or play:\n" + "\n".join(bad)


def test_the_training_path_check_follows_an_import(monkeypatch) -> None:
    """The check above is not vacuous: a launch module importing Table I's rollout, even inside
    a function, fails it with the chain."""
    fake = PACKAGE / "experiments" / "launch" / "_probe_table_i.py"
    monkeypatch.setitem(MODULES, "cnfctl.experiments.launch._probe_table_i", fake)
    source = "def f():\n    from cnfctl.experiments.evaluation.evaluate import rollout\n"
    monkeypatch.setattr(Path, "read_text", _reading({fake: source}))
    chain = "cnfctl.experiments.launch._probe_table_i -> cnfctl.experiments.evaluation.evaluate"
    with pytest.raises(AssertionError, match=chain):
        test_training_does_not_import_table_i_or_play()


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
    assert users and all(u.startswith("cnfctl/tracking/") for u in users), users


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


#: A bad config of each learner (overrides of ``cnfctl train``) and its one-line error: the
#: learner's check runs last, so every check of the config before it ran too.
BAD_TRAIN_CONFIGS = {
    "ars": (
        ["algo=ars", "algo.n_top=9", "algo.n_delta=4"],
        "algo.n_top=9 must not exceed algo.n_delta=4",
    ),
    "ppo": (["algo=ppo", "algo.gamma=2"], "algo.gamma=2.0 must be in (0, 1]"),
    "cma": (
        ["algo=cma", "algo.diagonal=maybe"],
        "algo.diagonal='maybe' must be true or false (its type in cnfctl/schema/)",
    ),
    "env": (["env.horizon=0"], "env.horizon=0 must be an integer in [1, 100000] steps"),
}
#: Refuses each config as ``cnfctl train`` does (compose and validate every sweep point), then
#: says which of torch, SB3 and PyBullet were imported.
REFUSE_AND_LIST = """
import json, sys
from cnfctl.errors import ConfigError
from cnfctl.experiments.launch.sweep import prepare
errors = {}
for name, (overrides, _) in json.loads(sys.argv[1]).items():
    try:
        prepare(overrides)
    except ConfigError as exc:
        errors[name] = str(exc)
heavy = [m for m in ("torch", "stable_baselines3", "sb3_contrib", "pybullet") if m in sys.modules]
print(json.dumps({"errors": errors, "imported": heavy}))
"""


def test_a_bad_training_config_is_refused_before_torch_is_imported(tmp_path) -> None:
    """Checking a training config (its schema, cnfctl/schema/) imports neither torch, SB3 nor
    PyBullet: a bad input costs no torch start."""
    proc = subprocess.run(
        [sys.executable, "-c", REFUSE_AND_LIST, json.dumps(BAD_TRAIN_CONFIGS)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.splitlines()[-1])
    assert out["errors"] == {name: msg for name, (_, msg) in BAD_TRAIN_CONFIGS.items()}
    assert out["imported"] == [], f"validating imported {out['imported']}"


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_a_model_saved_before_the_move_still_loads() -> None:
    """Committed models name their policy class ``cnfctl.policies.CNFPolicy`` (the path before
    the policies moved to cnfctl.learners.policies.actor_critic); they load, and act."""
    import numpy as np

    from cnfctl.learners.compat import custom_objects
    from cnfctl.learners.policies.actor_critic import CNFPolicy
    from cnfctl.learners.registry import load_policy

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


#: Modules allowed over :data:`MAX_MODULE_LINES`, with the reason.
LONG_MODULES = {
    # numba kernels: each compiled kernel is written out with its tested reference path beside it
    "cnfctl/core/flow_kernels.py",
}
#: The longest module allowed [lines] (one room, one idea).
MAX_MODULE_LINES = 600
#: The files of a run folder: written as literals only in cnfctl/runs.py (its owner).
RUN_FOLDER_FILES = {
    "config.yaml",
    "command.txt",
    "metrics.csv",
    "final.json",
    "model.zip",
    "checkpoints",
    "state.json",
    "rng.json",
    "rng.pkl",
    "learning_curve.png",
    "rollout.gif",
    "error.txt",
    "replay_episodes.csv",
}
#: The files of an evaluation's output folder: written as literals only in cnfctl/outputs.py.
EVAL_OUTPUT_FILES = {"table.csv", "table.md", "episodes.csv"}
#: The scripts (scripts/*.py): outside the package, under the same file-name check.
SCRIPTS = sorted((REPO / "scripts").glob("*.py"))
#: The one module that spells each set of file names (code elsewhere uses its constants).
FILE_NAME_OWNERS = {
    Path("cnfctl/runs.py"): RUN_FOLDER_FILES,
    Path("cnfctl/outputs.py"): EVAL_OUTPUT_FILES,
}


def string_constants(path: Path) -> list[tuple[str, int]]:
    """Every string literal of ``path`` outside docstrings, with its line."""
    tree = ast.parse(path.read_text())
    docstrings = {
        id(node.body[0].value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
        and node.body
        and isinstance(node.body[0], ast.Expr)
        and isinstance(node.body[0].value, ast.Constant)
    }
    found = []
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and id(node) not in docstrings
        ):
            found.append((node.value, node.lineno))
    return found


def test_no_module_is_longer_than_600_lines() -> None:
    long = [
        f"{path.relative_to(REPO)}: {n} lines"
        for path in MODULES.values()
        if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES
        and str(path.relative_to(REPO)) not in LONG_MODULES
    ]
    assert not long, "\n".join(long)


def test_the_learners_do_not_import_tracking() -> None:
    """The training loop emits events; the experiment layer tracks them."""
    bad = [
        f"{path.relative_to(REPO)}:{line} imports {dep}"
        for name, path in MODULES.items()
        if part(name) == "learners"
        for dep, line in package_deps(path)
        if part(dep) == "tracking"
    ]
    assert not bad, "\n".join(bad)


#: The learners' registry, and the typed config's (each learner's settings schema by name).
REGISTRIES = (Path("cnfctl/learners/registry.py"), Path("cnfctl/schema/__init__.py"))


def test_learner_names_are_compared_in_the_registry_only() -> None:
    """``algo.name`` is looked up in cnfctl/learners/registry.py; no other module compares a
    value to a learner's name (``== "ppo"``, ``in ("ars", "cma")``, ``{"ppo": ...}[name]``)."""
    from cnfctl.learners.registry import ALGOS

    names = set(ALGOS)
    bad = []
    for path in MODULES.values():
        if path.relative_to(REPO) in REGISTRIES:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare):
                operands = [node.left, *node.comparators]
                literals = [
                    c.value
                    for o in operands
                    for c in ([o] if isinstance(o, ast.Constant) else getattr(o, "elts", []))
                    if isinstance(c, ast.Constant)
                ]
                if names & set(literals):
                    bad.append(f"{path.relative_to(REPO)}:{node.lineno} compares to {literals}")
            elif isinstance(node, ast.Dict):
                keys = {k.value for k in node.keys if isinstance(k, ast.Constant)}
                if names & keys:
                    bad.append(f"{path.relative_to(REPO)}:{node.lineno} maps {sorted(keys)}")
            elif (
                isinstance(node, ast.MatchValue)
                and isinstance(node.value, ast.Constant)
                and node.value.value in names
            ):
                bad.append(f"{path.relative_to(REPO)}:{node.lineno} matches {node.value.value}")
    assert not bad, "\n".join(bad)


def names_a_file(value: str, files: set[str]) -> bool:
    """Is the literal ``value`` one of ``files``, or a path ending in or starting with one?"""
    ends = any(value.endswith(f"/{f}") or value.startswith(f"{f}/") for f in files)
    return value in files or ends


def test_file_names_are_written_by_their_owners_only() -> None:
    """cnfctl/runs.py owns the run folder: every other module (and script) asks a RunFolder
    for a file; cnfctl/outputs.py owns the evaluation outputs' names (``TABLE_CSV``,
    ``TABLE_MD``, ``EPISODES``)."""
    assert SCRIPTS, "no scripts/*.py found"
    bad = [
        f"{path.relative_to(REPO)}:{line} {value!r}"
        for path in [*MODULES.values(), *SCRIPTS]
        for owner, files in FILE_NAME_OWNERS.items()
        if path.relative_to(REPO) != owner
        for value, line in string_constants(path)
        if names_a_file(value, files)
    ]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(
    ("source", "caught"),
    [
        ('if cfg["algo"]["name"] == "ppo":\n    pass\n', True),
        ('ok = name in ("ars", "cma")\n', True),
        ('LABELS = {"ppo": "PPO"}\n', True),
        ('if cfg["algo"]["name"] == registry.DEFAULT:\n    pass\n', False),
    ],
)
def test_the_learner_name_check_catches_a_comparison(monkeypatch, source, caught) -> None:
    """The check above is not vacuous: a module comparing ``algo.name`` to a literal fails it."""
    fake = PACKAGE / "experiments" / "_probe_algo_name.py"
    monkeypatch.setitem(MODULES, "cnfctl.experiments._probe_algo_name", fake)
    monkeypatch.setattr(Path, "read_text", _reading({fake: source}))
    if caught:
        with pytest.raises(AssertionError, match="_probe_algo_name"):
            test_learner_names_are_compared_in_the_registry_only()
    else:
        test_learner_names_are_compared_in_the_registry_only()


@pytest.mark.parametrize("name", ["final.json", "table.md", "episodes.csv"])
def test_the_file_name_check_catches_a_literal(monkeypatch, name) -> None:
    """A module writing ``folder / "final.json"`` (or ``out / "table.md"``) itself fails the
    file-name check."""
    fake = PACKAGE / "experiments" / "_probe_file_name.py"
    monkeypatch.setitem(MODULES, "cnfctl.experiments._probe_file_name", fake)
    monkeypatch.setattr(
        Path, "read_text", _reading({fake: f'def f(d):\n    return d / "{name}"\n'})
    )
    with pytest.raises(AssertionError, match=f"_probe_file_name.py:2 '{name}'"):
        test_file_names_are_written_by_their_owners_only()


def _reading(fakes: dict[Path, str]):
    """``Path.read_text`` that answers ``fakes`` for their paths and reads every other file."""
    real = Path.read_text

    def read_text(self: Path, *args, **kwargs) -> str:
        return fakes[self] if self in fakes else real(self, *args, **kwargs)

    return read_text
