"""A griffe extension for the API reference of the documentation site (mkdocs.yml loads it into mkdocstrings).

Two things griffe cannot know from dpsac's source alone:

- ``Config``'s fields are declared through a helper, ``_f(default, help, source)``, that keeps each field's help
  text and the source of its default in the field's metadata (the command line is made from it). Read statically,
  every default would show as a call of ``_f`` and no field would have a description. This extension reads the
  fields themselves: the signature shows each default, and an "Attributes" section of the class's docstring
  lists each field with its help text, from the same metadata as ``dpsac train --help`` and the flag table of
  the training page.
- dpsac's docstrings are plain text that names paths such as ``<out>/<env>/<algo>/seed_<k>/``. Markdown would
  take ``<algo>`` for an HTML tag and drop it, so the ``<`` of such names is escaped outside code.
"""

from __future__ import annotations

import ast
import dataclasses
import re
from typing import Any

import griffe

CONFIG_PATH = "dpsac.config.Config"
# a `<name>` outside a code span: the `<` of an HTML tag to Markdown
_TAG = re.compile(r"<(?=[A-Za-z/])")
_CODE_SPAN = re.compile(r"(``.*?``|`[^`]*`)", re.DOTALL)


def escape_names(text: str) -> str:
    """``<out>/<env>`` as text, not HTML: escape each ``<`` that opens a name, except in code spans and fenced
    code blocks."""
    lines, fenced = [], False
    for line in text.split("\n"):
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced:
            parts = _CODE_SPAN.split(line)
            line = "".join(p if i % 2 else _TAG.sub("&lt;", p) for i, p in enumerate(parts))
        lines.append(line)
    return "\n".join(lines)


def field_docstring(help_text: str, source: str, default: Any) -> str:
    """A field's help text, its default and where the default comes from, as ``dpsac train --help`` has them.

    A default of ``None`` is resolved when the run starts; the help text says how.
    """
    return f"{help_text}. Default: ``{default!r}``" + (f", from {source}." if source else ".")


class DpsacAPI(griffe.Extension):
    """Config's fields with their defaults and help texts; the ``<name>`` placeholders of docstrings kept as text."""

    def on_class_members(self, *, node: ast.AST | griffe.ObjectNode, cls: griffe.Class, **kwargs: Any) -> None:
        if cls.path != CONFIG_PATH:
            return
        from dpsac.config import Config  # the fields' metadata: help texts built at import, f-strings included

        rows = []
        for f in dataclasses.fields(Config):
            attr = cls.members[f.name]
            assert isinstance(attr, griffe.Attribute), f.name
            # set before the dataclass extension makes the __init__ parameters of these values
            attr.value = repr(f.default)
            rows.append(f"    {f.name}: {field_docstring(f.metadata['help'], f.metadata.get('source', ''), f.default)}")
        assert cls.docstring is not None, "Config has a docstring"
        cls.docstring.value += "\n\nAttributes:\n" + "\n".join(rows)

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        if pkg.name != "dpsac":
            return
        for obj in _objects(pkg):
            if obj.docstring is not None:
                obj.docstring.value = escape_names(obj.docstring.value)


def _objects(obj: griffe.Object) -> list[griffe.Object]:
    """``obj`` and every object defined under it (aliases, imported names, left out: their targets are visited)."""
    found = [obj]
    for member in obj.members.values():
        if not member.is_alias and isinstance(member, griffe.Object):
            found += _objects(member)
    return found
