"""Atomic writes: the target appears whole or not at all, with ordinary permissions."""

import os
import stat

import pytest

from h2a_drake.io import atomic_path, write_json_atomic


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.json"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_has_umask_permissions(tmp_path):
    target = tmp_path / "out.json"
    write_json_atomic(target, {"a": 1})
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask
    assert target.read_text().strip() == '{\n  "a": 1\n}'


def test_replace_dir_swaps_a_finished_folder_in(tmp_path):
    from h2a_drake.io import replace_dir

    out = tmp_path / "models"
    out.mkdir()
    (out / "old.txt").write_text("old")
    new = tmp_path / ".models.tmp"
    new.mkdir()
    (new / "new.txt").write_text("new")
    replace_dir(new, out)
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"] and not new.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["models"]  # no old copy left behind
    fresh = tmp_path / ".fresh.tmp"
    fresh.mkdir()
    replace_dir(fresh, tmp_path / "absent")  # nothing to replace
    assert (tmp_path / "absent").is_dir()
