"""Output folders are complete or absent (cnfctl/outputs.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cnfctl.config import ConfigError
from cnfctl.outputs import atomic_folder


def test_a_failed_block_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(RuntimeError), atomic_folder(out) as tmp:
        (tmp / "half.txt").write_text("half")
        raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []


def test_a_foreign_folder_is_refused_and_an_earlier_output_replaced(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with (
        pytest.raises(ConfigError, match="exists and is not empty"),
        atomic_folder(out, replaces=("table.csv",)),
    ):
        pass
    assert (out / "notes.txt").read_text() == "mine"
    (out / "notes.txt").unlink()
    (out / "table.csv").write_text("old")
    with pytest.raises(RuntimeError), atomic_folder(out, replaces=("table.csv",)) as tmp:
        (tmp / "table.csv").write_text("new")
        raise RuntimeError("interrupted")
    assert (out / "table.csv").read_text() == "old"  # a failed replacement keeps the old one
    with atomic_folder(out, replaces=("table.csv",)) as tmp:
        (tmp / "table.csv").write_text("new")
    assert (out / "table.csv").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
