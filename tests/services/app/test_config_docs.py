"""The reference part of docs/configuration.md is generated from the config dataclasses and must not
drift from them; each service must read the config class the page documents for it."""

from __future__ import annotations

import ast
import difflib
import importlib
import math
from pathlib import Path

import pytest

from services.app.config_docs import BEGIN, END, PAGE, SERVICE_CONFIGS, render, value_text, with_reference
from services.app.registry import SERVICES


def test_page_matches_the_code():
    page = PAGE.read_text()
    expected = with_reference(page)
    if page != expected:
        diff = "".join(list(difflib.unified_diff(page.splitlines(True), expected.splitlines(True),
                                                 "on disk", "from the code"))[:60])
        pytest.fail(f"docs/configuration.md is out of date; regenerate it with "
                    f"python -m services.app.config_docs\n{diff}")


def test_every_service_section_is_documented():
    assert list(SERVICE_CONFIGS) == list(SERVICES)
    reference = render()
    assert "### Top level\n" in reference and "### `transport`\n" in reference
    for name in SERVICES:
        assert f"### `services.{name}`\n" in reference, name
    assert "| `max_views` | int | `40` |" in reference
    assert "Also at `services.retrieval.learned.matching`." in reference


@pytest.mark.parametrize("name", list(SERVICES))
def test_service_reads_the_documented_config(name):
    """The service's module calls ``service_config(..., "<name>", <the documented class>)``."""
    module = importlib.import_module(SERVICES[name].split(":")[0])
    calls = [node for node in ast.walk(ast.parse(Path(module.__file__).read_text()))
             if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "service_config"]
    read = {(call.args[1].value, call.args[2].id) for call in calls}
    assert read == {(name, SERVICE_CONFIGS[name].__name__)}


@pytest.mark.parametrize(("value", "text"), [
    ("ours", '"ours"'), ("", '""'), (None, "null"), (True, "true"), (40, "40"), (0.05, "0.05"),
    (math.radians(20), "0.349066"), ((-5.0, 5.0), "[-5.0, 5.0]"), (["tcp/127.0.0.1:7447"], '["tcp/127.0.0.1:7447"]'),
    ({}, "{}"),
])
def test_value_text(value, text):
    assert value_text(value) == text


def test_with_reference_replaces_only_between_the_markers():
    page = f"# Title\n\nprose\n\n{BEGIN}\nstale\n{END}\n\nmore prose\n"
    updated = with_reference(page)
    assert updated.startswith("# Title\n\nprose\n\n" + BEGIN + "\n\n### Top level\n")
    assert updated.endswith(f"\n{END}\n\nmore prose\n")
    assert "stale" not in updated
    assert with_reference(updated) == updated


def test_with_reference_needs_the_markers():
    with pytest.raises(ValueError, match="must hold the lines"):
        with_reference("# no markers\n")
