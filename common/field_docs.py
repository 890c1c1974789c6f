"""The documentation a dataclass carries, read back for the generated reference pages in ``docs/``.

The house style documents each field with a string literal right under it (and a module constant
the same way). Python keeps those literals only in the source, so they are read with :mod:`ast`.
``common.message_docs`` (docs/messages.md) and ``services.app.config_docs``
(docs/configuration.md) render them; their tests fail when a page and the code disagree.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import re
import textwrap
import types
import typing
from typing import Any


def _literal_docs(body: list[ast.stmt]) -> dict[str, str]:
    """Name -> the string literal that follows its (annotated) assignment in ``body``."""
    docs = {}
    for statement, following in zip(body[:-1], body[1:], strict=True):
        if not (isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)):
            continue
        if isinstance(statement, ast.AnnAssign) and isinstance(statement.target, ast.Name):
            names = [statement.target.id]
        elif isinstance(statement, ast.Assign):
            names = [t.id for t in statement.targets if isinstance(t, ast.Name)]
            names += [e.id for t in statement.targets if isinstance(t, ast.Tuple)
                      for e in t.elts if isinstance(e, ast.Name)]
        else:
            continue
        for name in names:
            docs[name] = inspect.cleandoc(following.value.value)
    return docs


def field_docstrings(cls: type) -> dict[str, str]:
    """Field name -> the docstring under the field, over ``cls`` and its dataclass bases.

    A field without one is absent from the result; a subclass's docstring wins over its base's.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"expected a dataclass, got {cls!r}")
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if klass is object or not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):  # defined where no source is kept
            continue
        (definition,) = ast.parse(source).body
        docs.update(_literal_docs(definition.body))
    return docs


def class_docstring(cls: type) -> str:
    """The docstring written in ``cls``'s source ("" when none; not the one ``dataclass`` makes up)."""
    try:
        (definition,) = ast.parse(textwrap.dedent(inspect.getsource(cls))).body
    except (OSError, TypeError):
        return ""
    return ast.get_docstring(definition) or ""


def module_docstrings(module: types.ModuleType) -> dict[str, str]:
    """Module-level name -> the docstring under its assignment."""
    return _literal_docs(ast.parse(inspect.getsource(module)).body)


def one_line(text: str) -> str:
    """``text`` on one line, safe inside a markdown table cell (pipes escaped, and ``<`` outside
    code spans, so that ``<catalog root>`` is not taken for an HTML tag)."""
    parts = re.split(r"(`+[^`]*`+)", " ".join(text.split()))
    return "".join(part if part.startswith("`") else part.replace("<", "&lt;") for part in parts).replace("|", "\\|")


def type_name(hint: Any) -> str:
    """A type hint in words for a reader of the docs: ``list of Wall``, ``map str → float``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        options = [type_name(a) for a in args if a is not type(None)]
        return " or ".join(options) + (" or null" if type(None) in args else "")
    if origin in (list, tuple) and (origin is list or (len(args) == 2 and args[1] is Ellipsis)):
        return f"list of {type_name(args[0])}" if args else "list"
    if origin is tuple:
        return "[" + ", ".join(type_name(a) for a in args) + "]"
    if origin is dict:
        if not args:
            return "map"
        value = type_name(args[1])
        return f"map {type_name(args[0])} → " + (f"({value})" if typing.get_origin(args[1]) is dict else value)
    if hint is Any:
        return "any"
    return getattr(hint, "__name__", str(hint))


def heading_anchor(heading: str) -> str:
    """The anchor GitHub gives a markdown heading (lower case, punctuation dropped, spaces to -)."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")
