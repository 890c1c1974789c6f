"""Reading field docstrings, type names and heading anchors back for the generated docs pages."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pytest

from common import codec
from common.field_docs import (
    class_docstring,
    field_docstrings,
    heading_anchor,
    module_docstrings,
    one_line,
    type_name,
)


@dataclass
class Base:
    """A base config."""

    speed_m_s: float = 0.5
    """Driving speed,
    metres per second."""
    turns: int = 8
    """Headings."""
    undocumented: bool = False


@dataclass
class Child(Base):
    turns: int = 4
    """Headings, fewer."""
    names: list[str] = field(default_factory=list)
    """Names | with a pipe."""


def test_field_docstrings_smoke():
    docs = field_docstrings(Base)
    assert docs == {"speed_m_s": "Driving speed,\nmetres per second.", "turns": "Headings."}


def test_field_docstrings_inherit_and_override():
    docs = field_docstrings(Child)
    assert docs["speed_m_s"].startswith("Driving speed")
    assert docs["turns"] == "Headings, fewer."
    assert "undocumented" not in docs


def test_field_docstrings_rejects_a_non_dataclass():
    with pytest.raises(TypeError, match="expected a dataclass"):
        field_docstrings(int)


def test_class_docstring_is_the_written_one():
    assert class_docstring(Base) == "A base config."
    assert class_docstring(Child) == ""  # not the signature dataclass() puts in __doc__


def test_module_docstrings_of_constants():
    docs = module_docstrings(codec)
    assert docs["MAX_MESSAGE_BYTES"] == "Largest payload a decoder accepts (bytes)."


def test_one_line_joins_and_escapes():
    assert one_line("Names |\n   with a pipe.") == "Names \\| with a pipe."
    assert one_line("In <root>/state (``<root>`` is `x<y`)") == "In &lt;root>/state (``<root>`` is `x<y`)"


@pytest.mark.parametrize(("hint", "words"), [
    (float, "float"),
    (str | None, "str or null"),
    (list[str], "list of str"),
    (tuple[str, ...], "list of str"),
    (tuple[float, float], "[float, float]"),
    (dict[str, float], "map str → float"),
    (dict[str, dict[str, Any]], "map str → (map str → any)"),
])
def test_type_name(hint, words):
    assert type_name(hint) == words


@pytest.mark.parametrize(("heading", "anchor"), [
    ("RGBDFrame", "rgbdframe"),
    ("Decoder limits", "decoder-limits"),
    ("`services.fusion.objects.association`", "servicesfusionobjectsassociation"),
    ("`services.planner.nbv.look_around`", "servicesplannernbvlook_around"),
])
def test_heading_anchor_as_github_makes_it(heading, anchor):
    assert heading_anchor(heading) == anchor
