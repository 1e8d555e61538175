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
