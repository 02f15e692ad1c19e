"""The one atomic file writer: a reader sees the old file or the new one, never a part."""

import os
import stat

import pytest

from shared.files import write_atomically


def test_a_new_file_gets_the_text_and_the_mode_and_no_temporary_is_left(tmp_path):
    path = tmp_path / "deep" / "keys.json"
    write_atomically(path, "secret\n", mode=0o600)
    assert path.read_text() == "secret\n"
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert [p.name for p in path.parent.iterdir()] == ["keys.json"]


def test_a_write_that_fails_leaves_the_old_file_whole(tmp_path):
    path = tmp_path / "store.json"
    write_atomically(path, "old")
    with pytest.raises(UnicodeEncodeError):
        write_atomically(path, "new \udcff")  # a lone surrogate cannot be encoded
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["store.json"]


def test_without_a_mode_the_file_is_as_readable_as_a_plain_write_makes_it(tmp_path):
    plain, atomic = tmp_path / "plain.json", tmp_path / "atomic.json"
    plain.write_text("{}")
    write_atomically(atomic, "{}")
    assert stat.S_IMODE(os.stat(atomic).st_mode) == stat.S_IMODE(os.stat(plain).st_mode)
