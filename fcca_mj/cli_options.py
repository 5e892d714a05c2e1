"""Command-line options generated from a pydantic model: `--field-name` per field, help and default from the field.

A default is written once, in the model: the option's own default is None (so a command can tell a flag
that was not given, e.g. on `tune --resume`) and the model fills it in, while the help text shows it.
Types and choices come from the annotation (int, float, str, a Literal, `X | None`); a bool field is
`--name/--no-name`. pydantic-settings has a CLI of its own, but it builds a whole parser around a
settings class; these options join the existing sub-commands, keep their flag names and leave the
values to `make_config`/`make_tune_config`, whose errors name the field and the fix.
"""

from __future__ import annotations

import argparse
import types
import typing
from collections.abc import Iterable
from pathlib import Path

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from fcca_mj import DATA


def option_of(name: str) -> str:
    """The option of a field: n_envs -> --n-envs."""
    return "--" + name.replace("_", "-")


def shown_default(field: FieldInfo) -> str | None:
    """The default as the help prints it; None where the field has none (required) or it is None, which the
    field's description explains."""
    if field.is_required() or field.default is None:
        return None
    value = field.default
    if isinstance(value, bool):
        return str(value).lower()  # as --set and JSON spell it
    if isinstance(value, float):
        return f"{value:g}"  # 1/3 as 0.333333
    # a file shipped with the package: by the name that finds it from any directory, not this install's path
    if isinstance(value, str) and Path(value).is_absolute() and Path(value).is_relative_to(DATA):
        return Path(value).relative_to(DATA).as_posix()
    return str(value)


def help_text(field: FieldInfo) -> str:
    shown = shown_default(field)
    text = field.description or ""
    if shown is not None:
        text = f"{text} (default: {shown})"
    return text.replace("%", "%%")  # argparse %-formats help strings


def _option_kwargs(name: str, annotation) -> dict:
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):  # X | None: the option takes an X
        inner = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(inner) != 1:
            raise TypeError(f"field {name!r}: no command-line option for {annotation}")
        return _option_kwargs(name, inner[0])
    if origin is typing.Literal:
        choices = list(typing.get_args(annotation))
        return {"type": type(choices[0]), "choices": choices}
    if annotation is bool:
        return {"action": argparse.BooleanOptionalAction}
    if annotation in (int, float):  # N and X: short, where the field name is already the option's name
        return {"type": annotation, "metavar": "N" if annotation is int else "X"}
    if annotation is str:
        return {"type": str}
    raise TypeError(f"field {name!r}: no command-line option for {annotation}")


def add_model_options(container, model: type[BaseModel], names: Iterable[str]) -> None:
    """One option per named field of `model` on a parser or argument group, its value stored under the
    field's name (None: not given)."""
    for name in names:
        field = model.model_fields[name]
        container.add_argument(option_of(name), dest=name, default=None, help=help_text(field),
                               **_option_kwargs(name, field.annotation))


def given(args: argparse.Namespace, names: Iterable[str]) -> dict:
    """The named fields whose option was given on the command line."""
    return {name: getattr(args, name) for name in names if getattr(args, name) is not None}
