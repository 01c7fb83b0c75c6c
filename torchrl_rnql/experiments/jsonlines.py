"""Records as JSON Lines: one record per line, each appended atomically.

The record files of the sweeps (``results.jsonl``) and of the bench (``rnql-bench``: the suite and its
tuning cells) are written here. :func:`append_record` makes one ``write`` of a complete line to a file
opened with ``O_APPEND``, then ``fsync``: the kernel puts each line at the end of the file whole, so
several processes may append to one file at once without a lock, and a record on disk stays there.
A writer killed in the middle of a write leaves at most a torn last line: :func:`read_records` skips a
line that is not JSON with a warning naming the file and the line, and the next append starts a fresh
line after it.
"""
from __future__ import annotations

import json
import os
import pathlib
import warnings

__all__ = ["append_record", "read_records"]


def append_record(path, record) -> None:
    """Append ``record`` (anything ``json.dumps`` takes) to ``path`` as one line; create the file and its folder."""
    path = pathlib.Path(path)
    line = (json.dumps(record) + "\n").encode()
    if b"\n" in line[:-1]:  # pragma: no cover - json.dumps escapes newlines in strings
        raise ValueError("a record must encode as one line")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_APPEND | os.O_CREAT, 0o644)  # read: the last byte
    try:
        size = os.fstat(fd).st_size
        if size and os.pread(fd, 1, size - 1) != b"\n":  # a killed writer's torn line: end it first
            line = b"\n" + line
        written = os.write(fd, line)
        if written != len(line):  # a full disk: the short line reads back as a torn one
            raise OSError(f"{path}: wrote {written} of {len(line)} bytes of a record")
        os.fsync(fd)
    finally:
        os.close(fd)


def read_records(path, *, numbered: bool = False) -> list:
    """The records of ``path`` in file order ([] if there is no such file). A line that is not JSON
    (a record a killed writer tore) is skipped with a warning naming the file and the line; blank
    lines are skipped. ``numbered``: ``(line number, record)`` pairs, for the callers that check
    each record's keys and name its line."""
    path = pathlib.Path(path)
    if not path.exists():
        return []
    records = []
    with open(path, "rb") as f:
        for number, raw in enumerate(f, 1):
            if not raw.strip():
                continue
            try:
                record = json.loads(raw)
            except ValueError:  # json.JSONDecodeError, and UnicodeDecodeError of a torn multi-byte character
                warnings.warn(f"{path}: line {number} is not a complete JSON record (a torn write?); skipped",
                              RuntimeWarning, stacklevel=2)
                continue
            records.append((number, record) if numbered else record)
    return records
