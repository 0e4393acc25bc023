"""The experiments' file writes are atomic: a crash while writing leaves the previous file and no temporary file."""

from __future__ import annotations

import json
import os
import stat

import pytest

from sb3_rtw.experiments.checkpoints import write_json
from sb3_rtw.experiments.common import atomic_file, write_text


def test_a_crash_while_writing_keeps_the_previous_file(tmp_path):
    path = tmp_path / "sub" / "table.md"
    write_text(str(path), "first\n")
    assert path.read_text() == "first\n"
    with pytest.raises(RuntimeError, match="crash"):
        with atomic_file(str(path)) as tmp:
            with open(tmp, "w") as f:
                f.write("half a tab")
            raise RuntimeError("crash")
    assert path.read_text() == "first\n"
    assert sorted(p.name for p in path.parent.iterdir()) == ["table.md"]


def test_write_json_replaces_the_file_and_keeps_the_suffix_for_writers(tmp_path):
    path = tmp_path / "result.json"
    write_json(str(path), {"pdms": 91.5})
    write_json(str(path), {"pdms": 92.0})
    assert json.loads(path.read_text()) == {"pdms": 92.0}
    with atomic_file(str(tmp_path / "fig.png"), suffix=".png") as tmp:
        assert tmp.endswith(".png")
        open(tmp, "wb").close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.png", "result.json"]


def test_written_files_have_the_usual_permissions(tmp_path):
    """Not the private 0600 of tempfile.mkstemp: results are shared files."""
    umask = os.umask(0o022)
    try:
        write_text(str(tmp_path / "recipes.md"), "table\n")
    finally:
        os.umask(umask)
    assert stat.S_IMODE((tmp_path / "recipes.md").stat().st_mode) == 0o644
