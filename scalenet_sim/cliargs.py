"""Command-line options generated from a config dataclass, so the dataclass is the documentation.

:func:`add_dataclass_arguments` adds one ``--flag`` per field of a dataclass: its help is the
field's attribute docstring (the string literal right after the field in the class body, read
with :mod:`ast`), its default the field's default, its ``choices`` those of a ``Literal[...]``
hint, its type the hint's (``int``, ``float``, ``str``; ``bool`` as a switch; a fixed-length
tuple as comma-separated values, ``LO,HI`` for a pair; a ``dict`` as a JSON object).
:func:`dataclass_kwargs` reads those flags back as keyword arguments of the dataclass. A field
whose flag cannot map 1:1 is skipped and given a small hand-written flag by the caller.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import json
import re
import textwrap
import types
import typing
from collections.abc import Callable, Collection, Mapping
from typing import Any

__all__ = [
    "add_dataclass_arguments",
    "dataclass_kwargs",
    "field_docs",
    "field_help",
    "tuple_parser",
]

_NO_DEFAULT = object()


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstring of every field of dataclass ``cls`` that has one (bases too).

    Args:
        cls: a dataclass.

    Returns:
        Field name → its docstring, :func:`inspect.cleandoc`-ed.
    """
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):  # pragma: no cover - a class defined without source
            continue
        node = ast.parse(source).body[0]
        assert isinstance(node, ast.ClassDef)
        for statement, following in zip(node.body, node.body[1:], strict=False):
            if (
                isinstance(statement, ast.AnnAssign)
                and isinstance(statement.target, ast.Name)
                and isinstance(following, ast.Expr)
                and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)
            ):
                docs[statement.target.id] = inspect.cleandoc(following.value.value)
    return docs


def _plain(text: str) -> str:
    """Docstring markup as help text: ``code`` and :role:`~a.b` as plain words, one line."""
    text = re.sub(
        r":[a-z]+:`(~?)([^`]+)`",
        lambda m: m[2].rsplit(".", 1)[-1] if m[1] else m[2],
        text,
    )
    text = re.sub(r"``([^`]+)``", r"\1", text)
    return " ".join(text.split())


def field_help(cls: type, name: str) -> str:
    """The docstring of field ``name`` of ``cls`` as one line of plain help text.

    Raises:
        ValueError: the field has no docstring.
    """
    doc = field_docs(cls).get(name)
    if not doc:
        raise ValueError(
            f"{cls.__qualname__}.{name} has no docstring: document the field (a string literal "
            "right after it) so that --help can show it"
        )
    return _plain(doc)


def tuple_parser(kind: type, length: int | None = 2) -> Callable[[str], tuple]:
    """An argparse ``type`` for ``length`` comma-separated ``kind`` values (None: any number ≥ 1).

    A pair also accepts a single value ``V``, meaning ``V,V``.
    """
    pair = length == 2
    shape = _tuple_metavar(length)

    def parse(text: str) -> tuple:
        parts = text.split(",")
        if pair and len(parts) == 1:
            parts = parts * 2
        if length is None:
            parts = [part.strip() for part in parts if part.strip()]
            if not parts:
                raise argparse.ArgumentTypeError(
                    f"expected one or more values {shape}; got {text!r}"
                )
        elif len(parts) != length:
            expected = "LO,HI or a single value" if pair else f"{length} values {shape}"
            raise argparse.ArgumentTypeError(f"expected {expected}; got {text!r}")
        try:
            return tuple(kind(part) for part in parts)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {kind.__name__} values {shape}; got {text!r}"
            ) from None

    return parse


def _tuple_metavar(length: int | None) -> str:
    if length is None:
        return "A[,B,...]"
    return "LO,HI" if length == 2 else ",".join("ABCDEFGHIJ"[:length])


def _json_object(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except ValueError:
        value = None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object ({{...}}); got {text!r}")
    return value


def _argument_spec(hint: Any, default: Any, where: str) -> dict[str, Any]:
    """The argparse keyword arguments (``type``, ``choices``, ``action``, ``metavar``) of a hint."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(members) != 1:
            raise TypeError(f"{where}: no single flag type for {hint}; skip it, add an adapter")
        return _argument_spec(members[0], default, where)
    if origin is typing.Literal:
        values = typing.get_args(hint)
        return {"choices": list(values), "type": type(values[0])}
    if hint is bool:
        return {"action": "store_false" if default is True else "store_true"}
    if hint in (int, float, str):
        return {"type": hint}
    if origin is tuple:
        kinds = typing.get_args(hint)
        if len(kinds) == 2 and kinds[1] is Ellipsis:  # tuple[X, ...]: any number of values
            return {"type": tuple_parser(kinds[0], None), "metavar": _tuple_metavar(None)}
        if kinds and Ellipsis not in kinds and all(k is kinds[0] for k in kinds):
            return {
                "type": tuple_parser(kinds[0], len(kinds)),
                "metavar": _tuple_metavar(len(kinds)),
            }
    if hint is dict or origin is dict:
        return {"type": _json_object, "metavar": "JSON"}
    raise TypeError(f"{where}: no flag type for {hint}; skip it and add an adapter")


def _show(value: Any) -> str:
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return str(value)


def add_dataclass_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *,
    skip: Collection[str] = (),
    rename: Mapping[str, str] | None = None,
    help_overrides: Mapping[str, str] | None = None,
    choices: Mapping[str, Collection[Any]] | None = None,
) -> list[str]:
    """Add one ``--flag`` per field of dataclass ``cls`` (see the module docstring).

    A field ``some_name`` gets ``--some-name`` (``--no-some-name`` for a ``bool`` that defaults
    to True) with ``dest="some_name"``; a field without a default is required; the help is the
    field's docstring and its default.

    Args:
        parser: the (sub-)parser or argument group to add the flags to.
        cls: the dataclass.
        skip: fields to leave out (given a hand-written flag, or not exposed).
        rename: field → flag, for flags whose name differs from the field's.
        help_overrides: field → help text instead of its docstring.
        choices: field → allowed values, for a field whose hint is not a ``Literal``.

    Returns:
        The fields added, in order.

    Raises:
        ValueError: a field added has no docstring (and no help override).
        TypeError: a field's hint has no flag type (skip it and add an adapter).
    """
    rename, help_overrides, choices = rename or {}, help_overrides or {}, choices or {}
    hints = typing.get_type_hints(cls)
    added = []
    for item in dataclasses.fields(cls):
        if item.name in skip or not item.init:
            continue
        default = item.default
        if default is dataclasses.MISSING and item.default_factory is not dataclasses.MISSING:
            default = item.default_factory()
        required = default is dataclasses.MISSING
        spec = _argument_spec(hints[item.name], default, f"{cls.__qualname__}.{item.name}")
        if item.name in choices:
            spec["choices"] = list(choices[item.name])
        flag = rename.get(item.name, "--" + item.name.replace("_", "-"))
        if spec.get("action") == "store_false":
            flag = rename.get(item.name, "--no-" + item.name.replace("_", "-"))
        if "action" not in spec and "choices" not in spec:
            spec.setdefault("metavar", flag.lstrip("-").replace("-", "_").upper())
        text = help_overrides.get(item.name) or field_help(cls, item.name)
        if not required and default is not None and not isinstance(default, bool | dict):
            text += f" (default: {_show(default)})"
        parser.add_argument(
            flag,
            dest=item.name,
            required=required,
            default=None if required else default,
            help=text.replace("%", "%%"),  # argparse %-formats help strings
            **spec,
        )
        added.append(item.name)
    parser.set_defaults(**{_fields_key(cls): tuple(added)})
    return added


def _fields_key(cls: type) -> str:
    return f"_dataclass_fields:{cls.__module__}.{cls.__qualname__}"


def dataclass_kwargs(cls: type, args: argparse.Namespace) -> dict[str, Any]:
    """The fields of ``cls`` that :func:`add_dataclass_arguments` added, as parsed in ``args``.

    Raises:
        KeyError: ``args`` did not come from a parser with ``cls``'s flags.
    """
    names = getattr(args, _fields_key(cls), None)
    if names is None:
        raise KeyError(f"no flags of {cls.__qualname__} in {args}")
    return {name: getattr(args, name) for name in names}
