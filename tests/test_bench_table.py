"""The README's bench table is the one scripts/bench_table.py writes from results/bench/figures.json
(the figures of `make bench`, recorded by bench/figures.py). Fast: no benchmark runs here."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parent.parent


def load(rel: str) -> ModuleType:
    """A module of bench/ or scripts/ (no packages) by its file."""
    path = REPO / rel
    spec = importlib.util.spec_from_file_location(f"_bench_table_test_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


table = load("scripts/bench_table.py")
figures = load("bench/figures.py")


def test_the_readme_has_the_bench_tables_markers_once() -> None:
    readme = (REPO / "README.md").read_text()
    section = readme.split("## Benchmarks (`make bench`)", 1)[1].split("\n## ", 1)[0]
    assert section.count(table.BEGIN) == 1 and section.count(table.END) == 1
    assert section.index(table.BEGIN) < section.index(table.END)


def test_the_readmes_bench_table_is_the_committed_figures() -> None:
    path = REPO / table.FIGURES
    if not path.exists():
        pytest.skip(
            f"no {table.FIGURES} yet: `make bench` writes it and the README's table from it "
            "(the table between the markers is still the last run's by hand)"
        )
    readme = (REPO / "README.md").read_text()
    assert table.table_in(readme) == table.render(json.loads(path.read_text())), (
        "the README's bench table is stale: run scripts/bench_table.py"
    )
    assert table.main(["--check"]) == 0


@pytest.fixture
def recorded(tmp_path: Path) -> Path:
    """A figures file as two bench scripts record it (made-up values, no benchmark run)."""
    path = tmp_path / "figures.json"
    one = [
        figures.figure("a_vs_b", "A vs B", "2.50× (25 µs vs 10 µs)", 2.5, at_most=3.0),
        figures.figure("untargeted", "C alone", "1.0 ms", 1e-3, unit="s"),
    ]
    figures.record("bench/one.py", one, path, args=[])
    reset = figures.figure("reset", "reset vs an episode", "6.0 %", 0.06, unit="%", at_most=0.05)
    figures.record("bench/two.py", [reset], path, args=["--quick"])
    return path


def test_figures_merge_by_key_and_carry_their_provenance(recorded: Path) -> None:
    data = json.loads(recorded.read_text())
    assert [f["key"] for f in data["figures"]] == ["a_vs_b", "untargeted", "reset"]
    assert set(data["machine"]) >= {"cpu", "cores", "memory", "os"}
    first = data["figures"][0]
    assert (first["target"], first["met"]) == ("≤ 3×", True)
    assert data["figures"][1]["target"] is None and data["figures"][1]["met"] is None
    assert (data["figures"][2]["target"], data["figures"][2]["met"]) == ("≤ 5 %", False)
    assert {f["script"] for f in data["figures"]} == {"bench/one.py", "bench/two.py"}
    assert all(f["commit"] and f["date"].endswith("UTC") for f in data["figures"])
    assert data["figures"][2]["args"] == "--quick"
    # the file names no machine's folders: --figures PATH is left out of the options
    assert figures.options(["--quick", "--figures", "x/f.json", "--figures=y.json"]) == ["--quick"]
    again = figures.figure("a_vs_b", "A vs B", "3.50× (35 µs vs 10 µs)", 3.5, at_most=3.0)
    figures.record("bench/one.py", [again], recorded, args=[])
    data = json.loads(recorded.read_text())
    assert [f["key"] for f in data["figures"]] == ["a_vs_b", "untargeted", "reset"]
    assert (data["figures"][0]["value"], data["figures"][0]["met"]) == (3.5, False)


def test_the_table_says_met_or_missed_and_follows_the_file(recorded: Path, tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n## Benchmarks\n\n{table.BEGIN}\nold rows\n{table.END}\n\nafter\n")
    assert table.main(["--figures", str(recorded), "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert "old rows" not in text and text.endswith(f"{table.END}\n\nafter\n")
    rows = table.table_in(text).splitlines()
    assert rows[2:] == [
        "| benchmark | measured | target |",
        "| --- | --- | --- |",
        "| A vs B | 2.50× (25 µs vs 10 µs) | ≤ 3× — met |",
        "| C alone | 1.0 ms | — |",
        "| reset vs an episode | 6.0 % | ≤ 5 % — missed |",
    ]
    assert "1 of 2 targets met" in rows[0] and "`bench/two.py --quick`" in rows[0]
    assert table.main(["--figures", str(recorded), "--readme", str(readme), "--check"]) == 0

    data = json.loads(recorded.read_text())
    data["figures"][0].update(measured="3.50× (35 µs vs 10 µs)", value=3.5, met=False)
    recorded.write_text(json.dumps(data))
    assert table.main(["--figures", str(recorded), "--readme", str(readme), "--check"]) == 1
    assert table.render(data) != table.table_in(text)
    assert "| A vs B | 3.50× (35 µs vs 10 µs) | ≤ 3× — missed |" in table.render(data)
