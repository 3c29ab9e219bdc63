"""Command-line flags made from a config dataclass: one flag per field, its docstring the help text.

Every command that takes settings of a config dataclass (``DatasetConfig``, ``VAEConfig``, the trainer's
config, ...) declares them with :func:`add_config_args` instead of writing each flag a second time, and
reads what was given with :func:`config_overrides`. A flag left out is absent from the overrides, so a
config file's value (or the dataclass default) stands; the values given are validated by
:func:`sumo_bev.config.from_dict` like any YAML value, so a bad one is a named ``ConfigError``.

Flag names: ``--field-name`` (underscores become dashes), or the name given in ``names``. Values:
``str`` fields take the text as it is; numbers, lists and optional values are read as YAML scalars
(``--lr 1e-4``, ``--hidden 128,64`` or ``--hidden [128,64]``, ``--hazard-scale none``); ``bool`` fields
get ``--flag`` / ``--no-flag``. Nested dataclasses and free mappings are not flags: set them in a
config file (or with ``--set`` where a command offers it).
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import types
import typing
from functools import lru_cache

import yaml

__all__ = ["add_config_args", "config_overrides", "field_docs", "flag_fields"]


@lru_cache(maxsize=None)
def _own_docs(cls) -> dict[str, str]:
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    body = ast.parse(src).body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
            docs[node.target.id] = inspect.cleandoc(nxt.value.value)
    return docs


def field_docs(cls) -> dict[str, str]:
    """{field name: the docstring written under it} of a dataclass, base classes included."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass):
            out.update(_own_docs(klass))
    return out


def _base(tp):
    """(the type without Optional, whether None is allowed)."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return (rest[0] if len(rest) == 1 else tp), True
    return tp, False


def _is_flag_type(tp) -> bool:
    tp, _ = _base(tp)
    if tp in (str, int, float, bool):
        return True
    if typing.get_origin(tp) in (list, tuple):
        return all(a in (str, int, float, Ellipsis) for a in typing.get_args(tp))
    return False


def flag_fields(cls) -> list[str]:
    """The fields of ``cls`` that can be flags (scalars, optional scalars, lists of scalars), in order."""
    hints = typing.get_type_hints(cls)
    return [f.name for f in dataclasses.fields(cls) if f.init and _is_flag_type(hints[f.name])]


class _NoneGiven:
    """``--flag none`` (the value None was asked for), as distinct from a flag left out."""

    def __repr__(self):
        return "none"


NONE = _NoneGiven()


def _yaml_value(text: str):
    """A flag's text as a YAML scalar or list; ``a,b`` is the list [a, b]; ``none``/``null`` is None."""
    s = text.strip()
    if s.lower() in ("none", "null", "~"):
        return NONE
    if "," in s and not s.startswith("["):
        s = f"[{s}]"
    try:
        return yaml.safe_load(s)
    except yaml.YAMLError:
        return text


def _parser_for(tp):
    """The text -> value function of a flag of type ``tp``: numbers as Python reads them (``3e-4``), the rest
    as YAML; text that does not parse is passed on as it is, for from_dict to name."""
    if tp in (int, float):
        def number(text: str):
            if text.strip().lower() in ("none", "null", "~"):
                return NONE
            try:
                return tp(text)
            except ValueError:
                return text
        return number
    if typing.get_origin(tp) in (list, tuple):
        def listed(text: str):
            v = _yaml_value(text)
            return v if isinstance(v, list) or v is NONE else [v]
        return listed
    return _yaml_value


def _default_text(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        v = f.default
    elif f.default_factory is not dataclasses.MISSING:
        v = f.default_factory()
    else:
        return "required"
    if isinstance(v, (list, tuple)):
        v = ",".join(map(str, v))
    return "none" if v is None else str(v)


def add_config_args(parser, cls, fields=None, *, exclude=(), prefix: str = "", names: dict | None = None,
                    title: str | None = None):
    """Add one flag per field of dataclass ``cls`` to ``parser`` (in an argument group ``title`` if given).

    fields: the field names to offer (default: every field :func:`flag_fields` allows, minus ``exclude``);
    prefix: put before each flag and dest (``--sac-lr`` -> dest ``sac_lr``); names: {field: flag name
    without dashes} for flags whose name differs from the field's (e.g. ``{"total_steps": "steps"}``).
    Returns the parser (or group). Every flag defaults to "not given" (``None``).
    """
    names = names or {}
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    by_name = {f.name: f for f in dataclasses.fields(cls)}
    allowed = flag_fields(cls)
    chosen = list(fields) if fields is not None else [n for n in allowed if n not in exclude]
    target = parser.add_argument_group(title) if title else parser
    for name in chosen:
        if name not in allowed:
            raise TypeError(f"{cls.__name__}.{name} cannot be a command-line flag (its type is {hints[name]!r})")
        f = by_name[name]
        tp, optional = _base(hints[name])
        flag = "--" + prefix.replace("_", "-") + names.get(name, name).replace("_", "-")
        dest = prefix.replace("-", "_") + name
        doc = docs.get(name, "")
        help_text = (doc + " " if doc else "") + f"[default: {_default_text(f)}]"
        help_text = help_text.replace("%", "%%")
        if tp is bool:
            target.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction, default=None, help=help_text)
        elif tp is str and not optional:
            target.add_argument(flag, dest=dest, default=None, metavar="TEXT", help=help_text)
        else:
            metavar = {int: "N", float: "X"}.get(tp, "LIST" if typing.get_origin(tp) in (list, tuple) else "VALUE")
            target.add_argument(flag, dest=dest, default=None, type=_parser_for(tp), metavar=metavar, help=help_text)
    return target


def config_overrides(args: argparse.Namespace, cls, fields=None, *, prefix: str = "") -> dict:
    """{field: value} of the flags made by :func:`add_config_args` that were given on the command line."""
    names = list(fields) if fields is not None else flag_fields(cls)
    out = {}
    for name in names:
        v = getattr(args, prefix.replace("-", "_") + name, None)
        if v is not None:
            out[name] = None if v is NONE else v
    return out
