"""The repository is self-contained and machine-independent.

- Code, configs, tests, benchmarks, the README and docs/ cite the documents a user of the
  repository has (docs/), never a specification or an issue tracker the repository does not
  ship.
- No committed text file names a machine's folders: temporary folders or absolute paths of a
  checkout or a home directory (outputs meant to be committed write paths relative to the
  working directory, exported run configs leave the machine's keys out).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
#: Where citations must resolve inside the repository.
CITING = ("cnfctl", "conf", "tests", "bench", "docs", "README.md")
#: A citation of the project's external specification, or of an issue by number.
CITATION = re.compile(r"\b" + "SP" + r"EC\b|(?i:\bissues?\s*#?\s*\d+)")
#: Files whose citations wait for another branch (none now).
PENDING: set[str] = set()
#: An absolute path under a temporary, checkout or home folder; a relative path that merely
#: contains such a folder name is fine (see the last test).
MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:" + "tmp|work|root|home|Users" + r")/")
BINARY_SUFFIXES = {".png", ".gif", ".zip", ".db", ".npz", ".pth", ".pkl", ".pt", ".jpg"}


def text_files(paths: list[Path]) -> list[Path]:
    out = []
    for p in paths:
        if p.suffix in BINARY_SUFFIXES or not p.is_file():
            continue
        head = p.read_bytes()[:8192]
        if b"\0" not in head:
            out.append(p)
    return out


def tracked_files() -> list[Path]:
    try:
        proc = subprocess.run(
            ["git", "-C", str(REPO), "ls-files", "-z"], capture_output=True, check=True
        )
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [REPO / name for name in proc.stdout.decode().split("\0") if name]


def citing_files() -> list[Path]:
    files = []
    for name in CITING:
        root = REPO / name
        found = [root] if root.is_file() else root.rglob("*")
        files += [p for p in found if "__pycache__" not in p.parts]
    return text_files(files)


def test_no_citation_of_documents_outside_the_repository() -> None:
    bad, pending = [], set()
    for path in citing_files():
        rel = str(path.relative_to(REPO))
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if CITATION.search(line):
                if rel in PENDING:
                    pending.add(rel)
                else:
                    bad.append(f"{rel}:{n}: {line.strip()[:100]}")
    assert not bad, "cite docs/ instead:\n" + "\n".join(bad)
    assert pending == PENDING, f"no citation left in {PENDING - pending}: remove it from PENDING"


def test_no_committed_text_file_names_a_machines_folders() -> None:
    bad = []
    for path in text_files(tracked_files()):
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if MACHINE_PATH.search(line):
                bad.append(f"{path.relative_to(REPO)}:{n}: {line.strip()[:100]}")
    assert not bad, "machine paths in committed files:\n" + "\n".join(bad)


def test_the_patterns_catch_what_they_should() -> None:
    issue = "Iss" + "ue"
    citation = f"see {'SP' + 'EC'} §5, {issue} 4 and {issue.lower()}s #6"
    assert len(CITATION.findall(citation)) == 3
    assert not CITATION.search("docs/environment.md; the study's targets; the spec of a range")
    for path in ("sqlite:////" + "tmp/wt/x.db", "out: /" + "work/main/runs", "/" + "home/me/x"):
        assert MACHINE_PATH.search(path), path
    for path in ("runs/tmp/x", "results/runs/train", "https://example.org/home/x"):
        assert not MACHINE_PATH.search(path), path


def test_the_recorded_commit_is_dirty_for_source_changes_not_for_results(tmp_path: Path) -> None:
    from cnfctl.runs import git_commit

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t", *args],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()

    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "table.csv").write_text("a\n")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-qm", "init")
    sha = git("rev-parse", "HEAD")
    assert git_commit(tmp_path) == sha
    (tmp_path / "results" / "table.csv").unlink()  # a study replacing committed results
    assert git_commit(tmp_path) == sha
    (tmp_path / "code.py").write_text("x = 2\n")
    assert git_commit(tmp_path) == f"{sha}-dirty"
    assert git_commit(tmp_path / "no-such-folder") == "unknown"


def test_no_committed_store_or_model_names_a_machines_folders() -> None:
    """SQLite stores (results/tune/optuna.db) and model zips are read as bytes (zips member by
    member): a path they hold would follow the results to every other machine."""
    import zipfile

    bad = []
    for path in tracked_files():
        if path.suffix == ".db":
            blobs = [path.read_bytes()]
        elif path.suffix == ".zip":
            with zipfile.ZipFile(path) as z:
                blobs = [z.read(n) for n in z.namelist()]
        else:
            continue
        if any(MACHINE_PATH.search(b.decode("latin-1")) for b in blobs):
            bad.append(str(path.relative_to(REPO)))
    assert not bad, "machine paths in committed stores or models: " + ", ".join(bad)


#: Where the text names modules a reader should find: the README, docs/ and conf/.
NAMING = ("README.md", "docs", "conf")
#: A file path of the repository's code: ``cnfctl/experiments/launch/slurm.py``,
#: ``learners/loop.py`` (below cnfctl/) or a bare ``evaluate.py``; and a folder of the package,
#: ``cnfctl/experiments/tune/``.
MODULE_PATH = re.compile(
    r"(?<![\w./-])((?:[A-Za-z_][\w-]*/)*[A-Za-z_]\w*\.py|cnfctl/(?:\w+/)+)(?![\w/-])"
)
#: A dotted module name of the package (``cnfctl.experiments.inspection.doc_figures``,
#: ``cnfctl.runs.REPLAY``) whose first part is a part of the package (so that MLflow tags like
#: ``cnfctl.role`` are not).
DOTTED = re.compile(r"(?<![\w.])cnfctl(?:\.[A-Za-z_]\w*)+")


def naming_files() -> list[Path]:
    files = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    return files + sorted((REPO / "conf").rglob("*.yaml"))


def top_level_names(path: Path) -> set[str]:
    """The names a module defines at its top level (functions, classes, assignments, imports)."""
    import ast

    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {t.id for t in targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.Import | ast.ImportFrom):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
    return names


def module_path_exists(ref: str, code: set[str]) -> bool:
    """Does ``ref`` (a :data:`MODULE_PATH` match) name a file or folder of the repository? A path
    with a folder resolves from the repository's root or from cnfctl/; a bare file name is any
    tracked file of that name (``code``: the tracked files' names)."""
    if "/" not in ref:
        return ref in code
    return any((root / ref).exists() for root in (REPO, REPO / "cnfctl"))


def dotted_name_exists(ref: str) -> bool:
    """Does ``ref`` (a :data:`DOTTED` match) name a module of the package, or a name defined at
    the top level of one? Names whose second part is no module of the package are not module
    names (MLflow tags: ``cnfctl.role``) and pass."""
    parts = ref.split(".")
    if not any((REPO / "cnfctl" / parts[1]).with_suffix(s).exists() for s in (".py", "")):
        return True
    for k in range(len(parts), 1, -1):
        base = REPO.joinpath(*parts[:k])
        module = base / "__init__.py" if base.is_dir() else base.with_suffix(".py")
        if module.is_file():
            return k == len(parts) or parts[k] in top_level_names(module)
    return False


def stale_module_references() -> list[str]:
    code = {p.name for p in tracked_files()}
    bad = []
    for path in naming_files():
        for n, line in enumerate(path.read_text().splitlines(), 1):
            refs = [m.group(1) for m in MODULE_PATH.finditer(line)]
            stale = [r for r in refs if not module_path_exists(r, code)]
            stale += [
                m.group(0) for m in DOTTED.finditer(line) if not dotted_name_exists(m.group(0))
            ]
            bad += [f"{path.relative_to(REPO)}:{n}: {r}" for r in stale]
    return bad


def test_every_module_path_named_in_the_readme_docs_and_conf_exists() -> None:
    """A module that moved leaves no reference to where it was (README, docs/*.md, conf/)."""
    bad = stale_module_references()
    assert not bad, "no such module (moved?):\n" + "\n".join(bad)


def test_the_module_path_check_catches_a_moved_module() -> None:
    code = {p.name for p in tracked_files()}
    found = [m.group(1) for m in MODULE_PATH.finditer("see `cnfctl/experiments/slurm.py` and")]
    assert found == ["cnfctl/experiments/slurm.py"]
    assert not module_path_exists("cnfctl/experiments/slurm.py", code)
    assert module_path_exists("cnfctl/experiments/launch/slurm.py", code)
    assert module_path_exists("learners/loop.py", code) and module_path_exists("job.py", code)
    assert not module_path_exists("nosuchmodule.py", code)
    assert [m.group(1) for m in MODULE_PATH.finditer("in cnfctl/experiments/tune/ (")] == [
        "cnfctl/experiments/tune/"
    ]
    assert dotted_name_exists("cnfctl.learners.stop.STOP") and dotted_name_exists("cnfctl.role")
    assert not dotted_name_exists("cnfctl.experiments.slurm")
    assert not dotted_name_exists("cnfctl.runs.NO_SUCH_NAME")
