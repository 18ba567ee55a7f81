"""The one registry style: names to classes, factories or values; lazy entries; clear errors."""

from __future__ import annotations

import sys

import pytest

from simify_scene.registry import Registry


def test_a_decorated_class_is_registered_and_knows_its_name():
    things = Registry("thing")

    @things.register("box")
    class Box:
        def __init__(self, size: float):
            self.size = size

    assert things.get("box") is Box and Box.name == "box"
    made = things.make("box", 0.1)
    assert isinstance(made, Box) and made.size == 0.1
    assert "box" in things and list(things) == ["box"] and len(things) == 1


def test_values_keep_their_registration_order():
    configs = Registry("config")
    configs.register("b", {"n": 2})
    configs.register("a", {"n": 1})
    assert configs.names() == ("b", "a")
    assert dict(configs.items()) == {"b": {"n": 2}, "a": {"n": 1}}


def test_unknown_name_lists_the_valid_ones():
    drivers = Registry("driver")
    drivers.register("sim", object())
    drivers.register("dry-run", object())
    with pytest.raises(ValueError, match=r"unknown driver 'arm'; valid: sim, dry-run"):
        drivers.get("arm")


def test_a_name_cannot_be_taken_twice():
    things = Registry("thing")
    things.register("a", 1)
    things.register("a", 1)  # the same object again: a module imported twice
    with pytest.raises(ValueError, match="thing 'a' is already registered"):
        things.register("a", 2)
    with pytest.raises(ValueError, match="already registered"):
        things.register_lazy("a", "json:dumps")


def test_a_lazy_entry_is_imported_on_first_use_only():
    lazy = Registry("codec")
    sys.modules.pop("colorsys", None)
    lazy.register_lazy("hls", "colorsys:rgb_to_hls")
    assert "colorsys" not in sys.modules and "hls" in lazy
    assert lazy.make("hls", 1.0, 0.0, 0.0) == (0.0, 0.5, 1.0)
    assert "colorsys" in sys.modules


def test_a_lazy_entry_must_name_module_and_attribute():
    with pytest.raises(ValueError, match="module:attribute"):
        Registry("codec").register_lazy("x", "colorsys.rgb_to_hls")
