"""Files and directories replaced whole: an interrupted write never leaves a half-written one."""

from __future__ import annotations

import json

from lerobot_vital.world_model.cache import swap_in_dir, write_json_atomic


def _dir(path, **files):
    path.mkdir(parents=True)
    for name, text in files.items():
        (path / name).write_text(text)
    return path


def test_swap_in_dir_replaces_the_whole_directory_and_clears_what_an_interrupted_call_left(tmp_path):
    target = _dir(tmp_path / "verifier", **{"config.json": "old", "stale.bin": "x"})
    _dir(tmp_path / "verifier.old", **{"config.json": "older"})  # a call killed between its two renames
    swap_in_dir(_dir(tmp_path / "verifier.tmp", **{"config.json": "new"}), target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["verifier"]
    assert sorted(p.name for p in target.iterdir()) == ["config.json"]
    assert (target / "config.json").read_text() == "new"


def test_swap_in_dir_makes_a_missing_target_and_its_parents(tmp_path):
    target = tmp_path / "a" / "b" / "verifier"
    swap_in_dir(_dir(tmp_path / "new", **{"config.json": "{}"}), target)
    assert (target / "config.json").read_text() == "{}" and not (tmp_path / "new").exists()


def test_write_json_atomic_leaves_no_temporary_file(tmp_path):
    path = tmp_path / "meta.json"
    write_json_atomic(path, {"a": 1})
    write_json_atomic(path, {"a": 2})
    assert json.loads(path.read_text()) == {"a": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["meta.json"]
