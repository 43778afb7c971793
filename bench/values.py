"""What a user writes (a ``--set`` value, a config file), checked before pydantic sees it: its
size, and no ``true``/``false`` where a number is meant.

A value is walked without recursion and with a budget, so no input can make the walk itself
slow: a YAML alias is a reference, and nine nested lists of nine aliases each ("billion
laughs") load in a millisecond as 9^9 entries that any later ``repr()`` or JSON dump would
spell out, for minutes.
"""

from __future__ import annotations

import json
import types
from collections.abc import Mapping, Sequence
from typing import Annotated, Any, Union, get_args, get_origin

from pydantic import BaseModel

from bench.errors import ConfigError

#: nesting deeper than any setting needs (a run config's own groups take three levels)
MAX_DEPTH = 32
#: entries in one value, all levels together (a YAML alias counted each time it is used)
MAX_ENTRIES = 100_000


def check_size(value: Any, where: str) -> None:
    """Refuse ``value`` (plain data: dicts, lists, scalars) nested more than MAX_DEPTH deep or
    holding more than MAX_ENTRIES entries; ``where`` names it in the message."""
    budget = MAX_ENTRIES
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, Mapping):
            children: Sequence[Any] = list(node.values())
        elif isinstance(node, (list, tuple)):
            children = node
        else:
            continue
        if depth >= MAX_DEPTH:
            raise ConfigError(too_deep(where))
        budget -= len(children)
        if budget < 0:
            raise ConfigError(f"{where} holds more than {MAX_ENTRIES:,} entries (a YAML alias "
                              "counts each time it is used): no setting is that big")
        stack.extend((child, depth + 1) for child in children)


def too_deep(where: str) -> str:
    """The message for a value nested past MAX_DEPTH (or past what a parser can read)."""
    return f"{where} is nested more than {MAX_DEPTH} levels deep (no setting nests that deep)"


def bool_for_number(model: type[BaseModel], values: Mapping[str, Any]) -> str | None:
    """``field: true is not a number`` for the first ``true``/``false`` given where ``model``
    takes only a number (pydantic reads true as 1 there: ``problems = true`` ran one
    problem), looking into tuples, lists and nested settings groups; None when there is none."""
    for key, value in values.items():
        field = model.model_fields.get(key)
        if field is not None:
            found = _bool_in(field.annotation, value, key)
            if found:
                return found
    return None


def _bool_in(annotation: Any, value: Any, where: str) -> str | None:
    annotation = _unwrapped(annotation)
    if isinstance(value, bool):
        return f"{where}: {json.dumps(value)} is not a number" if _number_only(annotation) \
            else None
    if isinstance(value, Mapping) and isinstance(annotation, type) and issubclass(
            annotation, BaseModel):
        found = bool_for_number(annotation, value)
        return f"{where}.{found}" if found else None
    if isinstance(value, (list, tuple)):
        origin, args = get_origin(annotation), get_args(annotation)
        if origin in (list, tuple, Sequence) and args:
            each = (args[:1] * len(value) if origin is not tuple or args[-1] is Ellipsis
                    else args)
            for i, (item_type, item) in enumerate(zip(each, value, strict=False)):
                found = _bool_in(item_type, item, f"{where}.{i}")
                if found:
                    return found
    return None


def _unwrapped(annotation: Any) -> Any:
    """``annotation`` without Annotated metadata, and an Optional's None."""
    while True:
        if get_origin(annotation) is Annotated:
            annotation = get_args(annotation)[0]
            continue
        if get_origin(annotation) in (Union, types.UnionType):
            kept = [a for a in get_args(annotation) if a is not type(None)]
            if len(kept) == 1:
                annotation = kept[0]
                continue
        return annotation


def _number_only(annotation: Any) -> bool:
    """Whether ``annotation`` takes numbers and no boolean: int, float, or a union of them."""
    if annotation in (int, float):
        return True
    if get_origin(annotation) in (Union, types.UnionType):
        kept = [_unwrapped(a) for a in get_args(annotation) if a is not type(None)]
        return bool(kept) and all(_number_only(a) for a in kept)
    return False
