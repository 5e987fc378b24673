"""YAML text -> a tree of plain values that remembers the line of every key and value.

Safe loading only: the text is *composed* by PyYAML's SafeLoader machinery into nodes (no
Python objects are ever constructed from tags), then converted here. Compared with
``yaml.safe_load`` this

- keeps the 1-based line of every mapping key and value (for messages naming file, line, key);
- refuses duplicate mapping keys (PyYAML silently keeps the last one);
- keeps mapping keys as their source text (``on:`` stays the string ``on``, ``1:`` is ``"1"``);
- reads ``1e-6`` and ``1e3`` as numbers (YAML 1.2; PyYAML's 1.1 resolver reads them as text);
- refuses tags other than the plain scalar/sequence/mapping ones (``!!python/...``, ``!!binary``),
  merge keys (``<<``), and alias expansion beyond a size budget ("billion laughs");
- refuses control characters, lone surrogates and non-characters anywhere in the text, also
  when a quoted escape (``"\\0"``, ``"\\ud800"``) makes them: names and texts reach terminals
  and HDF5 attributes, which cannot hold them;
- refuses numbers that are not plain decimals (``0x10``, ``0b101``, ``0o17``, ``010``, ``1_000``,
  ``1:30``): YAML 1.1 reads them as other values than a reader of the file would expect.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Union

import yaml

from roa_cli.errors import StudyError

#: the most nodes an expanded document may have (aliases count each time they are used)
MAX_NODES = 50_000
#: the deepest nesting accepted
MAX_DEPTH = 64

_TAG = "tag:yaml.org,2002:"
_SCALAR_TAGS = {_TAG + t for t in ("str", "int", "float", "bool", "null")}


class _Loader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 floats (``1e-6``, ``1E+3``, ``2e3``)."""


_Loader.add_implicit_resolver(
    _TAG + "float",
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"""),
    list("-+0123456789"))

#: the plain decimal spellings of numbers (YAML 1.2 core schema, plus ``inf``/``nan`` words)
_DECIMAL = re.compile(r"""^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$"""
                      r"""|^[-+]?\.(?:inf|Inf|INF|nan|NaN|NAN)$""")
#: a mantissa with a nonzero digit (a literal that must not be read as 0)
_NONZERO = re.compile(r"^[-+]?[0-9.]*[1-9]")
#: a leading zero, which YAML 1.1 reads as octal (``010`` is 8)
_OCTAL = re.compile(r"^[-+]?0[0-9]")
#: characters refused anywhere: C0 controls but tab, newline and carriage return; DEL; C1
#: controls; lone surrogates; the non-characters U+FFFE and U+FFFF
_BAD_CHAR = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f\ud800-\udfff\ufffe\uffff]")


@dataclass(frozen=True)
class YScalar:
    """A scalar: ``value`` is str, int, float, bool or None; ``text`` is its source text."""

    value: Any
    text: str
    line: int


@dataclass(frozen=True)
class YSeq:
    items: tuple["YNode", ...]
    line: int


@dataclass(frozen=True)
class YEntry:
    key: str
    key_line: int
    value: "YNode"


@dataclass(frozen=True)
class YMap:
    """A mapping in file order: ``entries[key]`` -> YEntry (key line and value)."""

    entries: dict[str, YEntry]
    line: int


YNode = Union[YScalar, YSeq, YMap]


def kind_name(node: YNode) -> str:
    """A word for messages: ``a mapping``, ``a list``, ``text 'abc'``, ``the number 3``..."""
    if isinstance(node, YMap):
        return "a mapping"
    if isinstance(node, YSeq):
        return "a list"
    v = node.value
    if v is None:
        return "nothing (null)"
    if isinstance(v, bool):
        return f"the boolean {node.text}"
    if isinstance(v, (int, float)):
        return f"the number {node.text}"
    return f"text {v!r}"


def parse_yaml(text: str, file: str | None = None) -> YNode | None:
    """Compose ``text`` (one YAML document) into a located tree; None for an empty document.

    Raises StudyError (exit code 2) with the line for syntax errors, duplicate keys, refused
    tags, merge keys and over-large documents.
    """
    bad = _BAD_CHAR.search(text)
    if bad is not None:
        raise StudyError(f"character {_describe_char(bad.group())} is not allowed in a study "
                         "file (control characters and lone surrogates, even in a comment)",
                         file=file, line=text.count("\n", 0, bad.start()) + 1)
    try:
        loader = _Loader(text)
    except yaml.YAMLError as exc:     # ReaderError: characters the YAML reader refuses
        raise StudyError(f"YAML syntax error: {' '.join(str(exc).split())}", file=file) from None
    try:
        try:
            _check_nesting(text, file)
            root = loader.get_single_node()
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            line = mark.line + 1 if mark is not None else None
            what = " ".join(p for p in (exc.context, exc.problem) if p)
            raise StudyError(f"YAML syntax error: {what}", file=file, line=line) from None
        except yaml.YAMLError as exc:
            raise StudyError(f"YAML syntax error: {exc}", file=file) from None
        except RecursionError:
            raise StudyError(f"document nested deeper than {MAX_DEPTH} levels",
                             file=file) from None
        if root is None:
            return None
        return _Converter(loader, file).convert(root, 0, "")
    finally:
        loader.dispose()


_OPEN = (yaml.FlowSequenceStartToken, yaml.FlowMappingStartToken,
         yaml.BlockSequenceStartToken, yaml.BlockMappingStartToken)
_CLOSE = (yaml.FlowSequenceEndToken, yaml.FlowMappingEndToken, yaml.BlockEndToken)


def _describe_char(ch: str) -> str:
    """``U+0007`` (with the character itself when it can be shown)."""
    code = f"U+{ord(ch):04X}"
    return code if _BAD_CHAR.match(ch) or not ch.isprintable() else f"{code} {ch!r}"


def _check_text(text: str, what: str) -> str | None:
    """Why a scalar or key made by YAML escapes cannot be used, or None."""
    bad = _BAD_CHAR.search(text)
    if bad is None:
        return None
    return (f"{what} contains the character {_describe_char(bad.group())} (from a quoted "
            "escape); control characters and lone surrogates are not allowed")


def _check_nesting(text: str, file: str | None) -> None:
    """Refuse deep nesting from the token stream (PyYAML's composer recurses per level)."""
    depth = 0
    for token in yaml.scan(text, Loader=_Loader):
        if isinstance(token, _OPEN):
            depth += 1
            if depth > MAX_DEPTH:
                raise StudyError(f"document nested deeper than {MAX_DEPTH} levels", file=file,
                                 line=token.start_mark.line + 1)
        elif isinstance(token, _CLOSE):
            depth -= 1


class _Converter:
    def __init__(self, loader: _Loader, file: str | None):
        self.loader = loader
        self.file = file
        self.count = 0

    def fail(self, message: str, node: yaml.Node, path: str) -> StudyError:
        return StudyError(message, file=self.file, line=node.start_mark.line + 1,
                          key=path or None)

    def convert(self, node: yaml.Node, depth: int, path: str) -> YNode:
        self.count += 1
        if self.count > MAX_NODES:
            raise self.fail(f"document too large (more than {MAX_NODES} nodes after expanding "
                            "aliases)", node, path)
        if depth > MAX_DEPTH:
            raise self.fail(f"document nested deeper than {MAX_DEPTH} levels (or an alias "
                            "refers to itself)", node, path.split("[")[0] or None)
        line = node.start_mark.line + 1
        if isinstance(node, yaml.ScalarNode):
            if node.tag not in _SCALAR_TAGS:
                raise self.fail(f"YAML tag '{_short(node.tag)}' is not allowed in a study file "
                                "(a study file is data)", node, path)
            why = _check_text(node.value, "the value")
            if why is not None:
                raise self.fail(why, node, path)
            try:
                value = self.loader.construct_object(node)
            except (yaml.YAMLError, ValueError) as exc:
                raise self.fail(f"bad scalar {node.value!r} ({exc})", node, path) from None
            if (isinstance(value, (int, float)) and not isinstance(value, bool)
                    and (not _DECIMAL.match(node.value)
                         or (isinstance(value, int) and _OCTAL.match(node.value)))):
                raise self.fail(f"'{node.value}' is not a plain decimal number: write numbers "
                                "in decimal (0x10, 0b101, 0o17, 010, 1_000 and 1:30 are not "
                                "accepted); quote it if it is text", node, path)
            if isinstance(value, float) and value == 0 and _NONZERO.match(node.value):
                raise self.fail(f"{node.value} is too small for a double (it would be read as "
                                "0); the smallest positive number is about 5e-324", node, path)
            return YScalar(value, node.value, line)
        if isinstance(node, yaml.SequenceNode):
            if node.tag != _TAG + "seq":
                raise self.fail(f"YAML tag '{_short(node.tag)}' is not allowed in a study file",
                                node, path)
            return YSeq(tuple(self.convert(n, depth + 1, f"{path}[{i}]")
                              for i, n in enumerate(node.value)), line)
        if isinstance(node, yaml.MappingNode):
            if node.tag != _TAG + "map":
                raise self.fail(f"YAML tag '{_short(node.tag)}' is not allowed in a study file",
                                node, path)
            entries: dict[str, YEntry] = {}
            for knode, vnode in node.value:
                if knode.tag == _TAG + "merge":
                    raise self.fail("YAML merge keys ('<<') are not supported in a study file; "
                                    "write the keys out", knode, path)
                if not isinstance(knode, yaml.ScalarNode):
                    raise self.fail("mapping keys must be plain names, not "
                                    f"{'lists' if isinstance(knode, yaml.SequenceNode) else 'mappings'}",
                                    knode, path)
                key = knode.value
                why = _check_text(key, "the key")
                if why is not None:
                    raise self.fail(why, knode, path)
                kpath = f"{path}.{key}" if path else key
                kline = knode.start_mark.line + 1
                if key in entries:
                    raise self.fail(f"duplicate key '{key}' (first given at line "
                                    f"{entries[key].key_line})", knode, kpath)
                entries[key] = YEntry(key, kline, self.convert(vnode, depth + 1, kpath))
            return YMap(entries, line)
        raise self.fail(f"unsupported YAML node {type(node).__name__}", node,
                        path)  # pragma: no cover


def _short(tag: str) -> str:
    return "!!" + tag[len(_TAG):] if tag.startswith(_TAG) else tag
