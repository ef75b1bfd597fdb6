"""``pipeline/settings.py`` without bpy: the kinds of setting and their refusals (numbers, switches,
choices, texts, sets of choices), each message naming the setting, the value and the domain."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _bake_helpers import bare_module


@pytest.fixture(scope="module")
def settings():
    return bare_module("pipeline.settings")


def test_every_default_lies_in_its_domain(settings):
    for name, s in settings.SETTINGS.items():
        assert s.check(s.default) == s.default, name
        assert s.domain(), name


def test_numbers_and_switches(settings):
    S = settings.Setting
    n = S("n", "N", "", 1, kind=int, lo=-settings.MAX_FRAME, hi=settings.MAX_FRAME)
    assert n.domain() == "an integer in -1048574..1048574"  # whole bounds print whole
    assert n.check(np.int64(3)) == 3 and n.check(4.0) == 4
    for bad in (1.5, "2", True, math.inf, None):
        with pytest.raises(settings.SettingError, match=rf"N \(n\) must be an integer in -1048574..1048574, got {bad!r}"):
            n.check(bad)
    f = S("f", "F", "", 0.5, lo=0.0, lo_open=True, hi=0.75)
    assert f.domain() == "a finite number > 0 and <= 0.75"
    b = S("b", "B", "", False, kind=bool)
    assert b.check(np.bool_(True)) is True
    with pytest.raises(settings.SettingError, match=r"B \(b\) must be True or False, got 0"):
        b.check(0)


def test_choices_texts_and_sets(settings):
    S = settings.Setting
    items = (("A", "Alpha", "first"), ("BB", "Beta", "second"), ("C", "Gamma", "third"))
    one = S("one", "One", "", "A", kind=str, choices=items)
    assert settings.choice_ids(one) == ("A", "BB", "C") and one.domain() == "one of A, BB, C"
    assert one.check("bb") == "BB"  # case does not matter; the id is returned
    for bad in ("D", "", 1, None):
        with pytest.raises(settings.SettingError, match=rf"One \(one\) must be one of A, BB, C, got {bad!r}"):
            one.check(bad)
    text = S("text", "Text", "", "x", kind=str)
    assert text.check("//cache") == "//cache" and text.domain() == "a non-empty text"
    for bad in ("", "  ", 3, None):
        with pytest.raises(settings.SettingError, match=r"Text \(text\) must be a non-empty text"):
            text.check(bad)
    many = S("many", "Many", "", ("A",), kind=tuple, choices=items)
    assert many.domain() == "one or more of A, BB, C"
    assert many.check(["c", "A"]) == ("A", "C")  # the order of the choices
    with pytest.raises(settings.SettingError, match=r"each once, got \['c', 'A', 'C'\]"):  # a repeat is refused, not merged
        many.check(["c", "A", "C"])
    for bad in ((), "A", None, ["A", "E"]):
        with pytest.raises(settings.SettingError, match=r"Many \(many\) must be one or more of A, BB, C, got "):
            many.check(bad)


def test_integer_choices_and_optional_texts(settings):
    S = settings.Setting
    depth = S("depth", "Depth", "", 8, kind=int, choices=(("8", "8-bit", ""), ("16", "16-bit", "")))
    assert depth.domain() == "one of 8, 16" and depth.check(16) == 16 and depth.check(np.int64(8)) == 8
    assert depth.check(16.0) == 16 and type(depth.check(16.0)) is int
    for bad in (12, "8", True, 8.5, None):
        with pytest.raises(settings.SettingError, match=rf"Depth \(depth\) must be one of 8, 16, got {bad!r}"):
            depth.check(bad)
    name = S("name", "Name", "", "", kind=str, optional=True)
    assert name.check("") == "" and name.check("UVMap") == "UVMap" and name.domain() == "a text (empty: none)"
    for bad in ("  ", 3, None):
        with pytest.raises(settings.SettingError, match=r"Name \(name\) must be a text \(empty: none\)"):
            name.check(bad)
    # the maps' own (issue 20): the bit depth and the UV map are these kinds
    assert settings.SETTINGS["normal_depth"].domain() == "one of 8, 16" and settings.check("uv_map", "") == ""
