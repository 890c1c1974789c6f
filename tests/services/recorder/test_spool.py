"""The recorder's spooled file: a disk that refuses bytes delays them, it does not lose them."""

from __future__ import annotations

import errno
import os

import pytest

from services.recorder import spool
from services.recorder.spool import SpooledFile


def test_bytes_the_disk_refuses_stay_spooled_and_are_written_once_it_takes_them(tmp_path, monkeypatch):
    path = tmp_path / "recording.bin"
    stream = SpooledFile(path)
    stream.write(b"abc")
    stream.flush()
    real_write, budget = os.write, {"bytes": 2}

    def full_disk(fd, data):  # takes two more bytes, then the disk is full
        if budget["bytes"] <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        taken = real_write(fd, bytes(data[: budget["bytes"]]))
        budget["bytes"] -= taken
        return taken

    monkeypatch.setattr(spool.os, "write", full_disk)
    stream.write(b"defgh")
    with pytest.raises(OSError, match="No space left"):
        stream.flush()
    assert path.read_bytes() == b"abcde" and stream.pending_bytes == 3 and stream.tell() == 8
    stream.write(b"ij")  # still taken while the disk is full
    with pytest.raises(OSError):
        stream.close()
    assert not stream.closed
    monkeypatch.setattr(spool.os, "write", real_write)  # space again
    stream.close()
    assert path.read_bytes() == b"abcdefghij" and stream.closed and stream.pending_bytes == 0


def test_an_appended_file_goes_on_where_it_ended(tmp_path):
    path = tmp_path / "lines.jsonl"
    path.write_bytes(b"one\n")
    stream = SpooledFile(path, append=True)
    assert stream.tell() == 4
    stream.write(b"two\n")
    stream.close()
    assert path.read_bytes() == b"one\ntwo\n"
    with pytest.raises(ValueError, match="closed"):
        stream.write(b"x")
