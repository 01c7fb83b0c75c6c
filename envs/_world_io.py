"""The text layer of world files (:mod:`rnql_envs.world_file` uses it): parsers and atomic writes.

- :func:`load_yaml`: PyYAML's safe loader (libyaml's parser when installed) with YAML 1.2 numbers
  (``1e308``, ``5e2`` and ``1e-3`` are floats, ``010`` is ten; PyYAML's YAML 1.1 rule reads the
  first three as strings and ``010`` as eight) and duplicate keys refused;
- :func:`load_json`: ``json.loads`` with duplicate keys refused;
- :func:`dump_yaml`: ``yaml.safe_dump`` with the same number rule, so what it writes reads back;
- :func:`atomic_write`: temporary file, fsync, ``os.replace``.

A repeated key raises :class:`DuplicateKey`, which :mod:`rnql_envs.world_file` turns into a
``WorldFileError`` naming the file, the key and the line.
"""

from __future__ import annotations

import contextlib
import json
import json.decoder
import json.scanner
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import yaml

__all__ = ["DuplicateKey", "atomic_write", "dump_yaml", "load_json", "load_yaml"]




class DuplicateKey(Exception):
    """A key repeated within one mapping: the key, its line and the line of its first use."""

    def __init__(self, key: Any, line: int, first: int) -> None:
        super().__init__(key, line, first)
        self.key, self.line, self.first = key, line, first


_YAML_INT = "tag:yaml.org,2002:int"
_YAML_FLOAT = "tag:yaml.org,2002:float"
_YAML_MERGE = "tag:yaml.org,2002:merge"
# YAML 1.2 (core schema) numbers, with YAML 1.1's "_" digit separators still allowed. PyYAML follows
# YAML 1.1, which reads 1e308 and 5e2 as strings (a float needs a dot, an exponent a sign) and 010
# as eight (octal).
_INT_RE = re.compile(r"^(?:[-+]?0b[01_]+|[-+]?0x[0-9a-fA-F_]+|[-+]?[0-9][0-9_]*)$")
_FLOAT_RE = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?[0-9][0-9_]*\.(?:[eE][-+]?[0-9]+)?
        |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
    re.X,
)
_MAX_INT_DIGITS = 300  # a longer integer is read as a float (+-inf beyond 1.8e308), as JSON's are


def _yaml_1_2_numbers(cls: type) -> type:
    """Give a PyYAML loader or dumper class YAML 1.2's int and float resolution (on this class only)."""
    cls.yaml_implicit_resolvers = {
        ch: [(tag, rx) for tag, rx in resolvers if tag not in (_YAML_INT, _YAML_FLOAT)]
        for ch, resolvers in cls.yaml_implicit_resolvers.items()
    }
    cls.add_implicit_resolver(_YAML_INT, _INT_RE, list("-+0123456789"))
    cls.add_implicit_resolver(_YAML_FLOAT, _FLOAT_RE, list("-+0123456789."))
    return cls


def _int_value(text: str) -> int | float:
    digits = text.replace("_", "")
    sign = -1 if digits.startswith("-") else 1
    digits = digits.lstrip("+-")
    if digits[:2] in ("0b", "0x"):
        return sign * int(digits[2:], 2 if digits[1] == "b" else 16)
    if len(digits) > _MAX_INT_DIGITS:
        return sign * float(digits)
    return sign * int(digits, 10)  # leading zeros are decimal (YAML 1.2), not octal


@_yaml_1_2_numbers
class _WorldYAMLLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # libyaml's parser when installed
    """``yaml.safe_load`` with YAML 1.2 numbers and duplicate keys refused."""

    def construct_yaml_int(self, node):
        return _int_value(self.construct_scalar(node))

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == _YAML_MERGE:  # "<<: *base" merges; explicit keys may override it
                    continue
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                try:
                    first = seen.get(key)
                except TypeError:  # an unhashable key: the base class reports it
                    continue
                if first is not None:
                    raise DuplicateKey(key, line, first)
                seen[key] = line
        return super().construct_mapping(node, deep=deep)


_WorldYAMLLoader.add_constructor(_YAML_INT, _WorldYAMLLoader.construct_yaml_int)


@_yaml_1_2_numbers
class _WorldYAMLDumper(yaml.SafeDumper):
    """``yaml.safe_dump`` that quotes the strings :class:`_WorldYAMLLoader` would read as numbers."""


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` with YAML 1.2 numbers; a repeated key raises :class:`DuplicateKey`."""
    loader = _WorldYAMLLoader(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()


def _json_object(s_and_end, strict, scan_once, object_hook, object_pairs_hook, memo=None, _ws=json.decoder.WHITESPACE.match):
    """:func:`json.decoder.JSONObject` that refuses a repeated key, naming its line."""
    s, end = s_and_end
    result: dict[str, Any] = {}
    first: dict[str, int] = {}
    end = _ws(s, end).end()
    if s[end:end + 1] == "}":
        return result, end + 1
    while True:
        if s[end:end + 1] != '"':
            raise json.JSONDecodeError("Expecting property name enclosed in double quotes", s, end)
        key_at = end
        key, end = json.decoder.scanstring(s, end + 1, strict)
        if key in first:
            line = s.count("\n", 0, key_at) + 1
            raise DuplicateKey(key, line, s.count("\n", 0, first[key]) + 1)
        first[key] = key_at
        end = _ws(s, end).end()
        if s[end:end + 1] != ":":
            raise json.JSONDecodeError("Expecting ':' delimiter", s, end)
        end = _ws(s, end + 1).end()
        try:
            value, end = scan_once(s, end)
        except StopIteration as err:
            raise json.JSONDecodeError("Expecting value", s, err.value) from None
        result[key] = value
        end = _ws(s, end).end()
        nxt = s[end:end + 1]
        if nxt == "}":
            return result, end + 1
        if nxt != ",":
            raise json.JSONDecodeError("Expecting ',' delimiter", s, end)
        end = _ws(s, end + 1).end()


class _WorldJSONDecoder(json.JSONDecoder):
    """``json.loads`` with duplicate keys refused (the pure-Python scanner, which calls
    :func:`_json_object` for every object) and over-long integers read as floats."""

    def __init__(self) -> None:
        super().__init__(parse_int=lambda t: int(t) if len(t.lstrip("-")) <= _MAX_INT_DIGITS else float(t))
        self.parse_object = _json_object
        self.scan_once = json.scanner.py_make_scanner(self)


def load_json(text: str) -> Any:
    """``json.loads``; a repeated key raises :class:`DuplicateKey`, a 300-digit integer reads as a float."""
    return _WorldJSONDecoder().decode(text)


def dump_yaml(data: dict) -> str:
    """``yaml.safe_dump`` (keys in order, UTF-8 text) quoting the strings :func:`load_yaml` would read as numbers."""
    return yaml.dump(data, Dumper=_WorldYAMLDumper, sort_keys=False, allow_unicode=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: another user's live process
        return True
    return True


def _remove_stale_temporaries(path: Path) -> None:
    """Remove the temporaries of ``path`` left by writers that died (SIGKILL, power loss) mid-write.

    A temporary is named ``.<name>.<pid>.<random>.tmp``; one whose process no longer runs is
    litter. A live writer's temporary (another process writing the same file) is left alone.
    """
    prefix = f".{path.name}."
    try:
        names = os.listdir(path.parent)
    except OSError:
        return
    for name in names:
        if not (name.startswith(prefix) and name.endswith(".tmp")):
            continue
        pid = name[len(prefix):-len(".tmp")].split(".", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            with contextlib.suppress(OSError):
                os.unlink(path.parent / name)


def atomic_write(path, data) -> None:
    """Write ``data`` to ``path`` atomically: the old file or the new one, never a torn one.

    ``data`` is ``bytes``, or a callable ``write(file)`` that writes into a binary file object. It
    goes to a temporary file beside ``path`` (``.<name>.<pid>.<random>.tmp``), is fsynced and
    renamed over ``path``, then the folder is fsynced. The new file gets the mode ``open()`` would
    give it (``0o666`` less the umask), or the mode of the file it replaces. A write that fails
    (a full disk, a signal) leaves the old file and removes its temporary; temporaries that killed
    writers left behind are removed by the next write of the same file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(path)
    try:
        mode = path.stat().st_mode & 0o7777  # replacing a file keeps its permissions
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask  # what open() would have given a new file
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    if hasattr(os, "O_DIRECTORY"):  # make the rename itself durable (POSIX)
        with contextlib.suppress(OSError):
            dir_fd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)
