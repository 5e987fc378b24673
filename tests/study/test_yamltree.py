"""The located YAML tree: lines, keys as text, YAML 1.2 numbers, refusals."""

from __future__ import annotations

import math

import pytest

from roa_cli.errors import StudyError
from roa_cli.study.yamltree import YMap, YScalar, YSeq, parse_yaml

TEXT = """\
# comment
top:
  on: yes
  1: one
  nums: [1e-6, 2E3, 1.0e3, 1.5, -16, .inf, 3]
  text: "1e-6"
  block: |
    line one
    line two
list:
  - a
  - {b: 2}
"""


def test_lines_keys_and_values():
    root = parse_yaml(TEXT)
    assert isinstance(root, YMap) and list(root.entries) == ["top", "list"]
    top = root.entries["top"]
    assert top.key_line == 2
    entries = top.value.entries
    assert list(entries) == ["on", "1", "nums", "text", "block"]        # keys stay text
    assert entries["on"].value.value is True and entries["on"].key_line == 3
    nums = entries["nums"].value
    assert isinstance(nums, YSeq) and nums.line == 5
    assert [n.value for n in nums.items] == [1e-6, 2000.0, 1000.0, 1.5, -16, math.inf, 3]
    assert [n.text for n in nums.items][:2] == ["1e-6", "2E3"]
    assert entries["text"].value.value == "1e-6"                       # quoted stays text
    assert entries["block"].value.value == "line one\nline two\n"
    items = root.entries["list"].value.items
    assert [i.line for i in items] == [11, 12]
    assert isinstance(items[1], YMap) and items[1].entries["b"].value == YScalar(2, "2", 12)


def test_empty_and_refusals():
    assert parse_yaml("") is None and parse_yaml("# nothing\n") is None
    with pytest.raises(StudyError, match="duplicate key 'a' \\(first given at line 2\\)") as info:
        parse_yaml("x:\n  a: 1\n  a: 2\n", file="f.yaml")
    assert (info.value.file, info.value.line, info.value.key) == ("f.yaml", 3, "x.a")
    with pytest.raises(StudyError, match="plain names"):
        parse_yaml("? [a, b]\n: 1\n")
    with pytest.raises(StudyError, match="syntax error") as info:
        parse_yaml("a: 1\nb: [1, 2\nc: 3\n")
    assert info.value.line is not None
    with pytest.raises(StudyError, match="deeper"):
        parse_yaml("a: " + "[" * 80 + "]" * 80 + "\n")
    with pytest.raises(StudyError, match="tag"):
        parse_yaml("a: !!set {x, y}\n")
    with pytest.raises(StudyError, match="more than one document|syntax error"):
        parse_yaml("a: 1\n---\nb: 2\n")
    with pytest.raises(StudyError, match="deeper"):
        parse_yaml("a: " + "[" * 1500 + "]" * 1500 + "\n")       # PyYAML's own recursion
    with pytest.raises(StudyError, match="refers to itself") as info:
        parse_yaml("a: &a [*a]\n")
    assert info.value.key == "a"
