"""One line per problem of a pydantic validation error: the key, the value and what is allowed there.

Used by the station file (app.config) and the ground-station settings (app.gcs.config) alike.
"""
from __future__ import annotations

from types import UnionType
from typing import Annotated, Any, Literal, Union, get_args, get_origin

from pydantic import BaseModel, ValidationError


def _walk(model: type[BaseModel], loc: tuple[Any, ...]) -> tuple[Any, list[Any], int]:
    """(annotation, constraints, loc parts that name it) of the value at `loc`: models are walked by field name,
    list indices and a mapping field's key are part of the name; the parts after a plain field (pydantic's tags of
    the union member that was tried) are not."""
    current: Any = model
    annotation: Any = None
    metadata: list[Any] = []
    used = 0
    for i, part in enumerate(loc):
        if isinstance(current, type) and issubclass(current, BaseModel) and part in current.model_fields:
            info = current.model_fields[part]
            annotation, metadata, used = info.annotation, list(info.metadata), i + 1
            current = _unwrap_model(annotation)
        elif isinstance(part, int) and current is not None:
            used = i + 1
        elif used == i and get_origin(annotation) in (dict, tuple, list):  # a mapping's key or a list index:
            item = get_args(annotation)[-1 if get_origin(annotation) is dict else 0]  # the item's type, limits
            annotation, *metadata = get_args(item) if get_origin(item) is Annotated else (item,)
            used = i + 1
            break
        else:
            break
    return (None if current is not None else annotation), metadata, used


def _field_range(model: type[BaseModel], loc: tuple[Any, ...]) -> str:
    """Describe the allowed values of the field at `loc` (bounds, choices, type)."""
    annotation, metadata, _ = _walk(model, loc)
    if annotation is None:
        return ""
    bounds = _bounds_text(metadata)
    shown = _type_name(annotation)
    if not bounds or "one of" in shown or "true or false" in shown or " or " in shown:
        return "; ".join(p for p in (bounds, shown) if p)
    return bounds


def _bounds_text(metadata: list[Any]) -> str:
    """'>= 0.0 and <= 30.0' of a field's constraints (Field(...) inside Annotated included); '' without any."""
    bounds = {}
    for meta in [m for item in metadata for m in getattr(item, "metadata", [item])]:
        for key in ("gt", "ge", "lt", "le", "min_length", "max_length"):
            value = getattr(meta, key, None)
            if value is not None:
                bounds[key] = value
    lo = bounds.get("ge", bounds.get("gt"))
    hi = bounds.get("le", bounds.get("lt"))
    lo_s = "" if lo is None else ("> " if "gt" in bounds else ">= ") + str(lo)
    hi_s = "" if hi is None else ("< " if "lt" in bounds else "<= ") + str(hi)
    return " and ".join(s for s in (lo_s, hi_s) if s)


def _type_name(annotation: Any) -> str:
    """`float | None` -> 'float or null', Literal -> 'one of [...]', bool -> 'true or false'; a union member's
    bounds are named with it ('float >= 0.05 and <= 10.0 or one of ['auto']')."""
    if get_origin(annotation) is Annotated:
        inner, *metadata = get_args(annotation)
        return " ".join(p for p in (_type_name(inner), _bounds_text(metadata)) if p)
    if annotation is bool:
        return "true or false"
    if annotation is type(None):
        return "null"
    if get_origin(annotation) is Literal:
        return f"one of {list(get_args(annotation))}"
    if get_origin(annotation) in (tuple, list):
        return f"a list of {_type_name(get_args(annotation)[0])}"
    if get_origin(annotation) in (Union, UnionType):
        return " or ".join(_type_name(arg) for arg in get_args(annotation))
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")


def _unwrap_model(annotation: Any) -> Any:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()) or ():
        found = _unwrap_model(arg)
        if found is not None:
            return found
    return None


def describe_problems(exc: ValidationError, model: type[BaseModel], prefix: tuple[str, ...] = ()) -> list[str]:
    """One line per problem of `exc` (raised validating `model`, found under `prefix` in the station file): the key,
    the value and what is allowed (bounds, choices, type), or the unknown key and the keys allowed there."""
    problems: dict[str, str] = {}
    for err in exc.errors():
        loc = tuple(err.get("loc", ()))
        value = err.get("input")
        value_s = "missing" if err.get("type") == "missing" else repr(value)
        if isinstance(value, dict) and err.get("type") != "extra_forbidden":
            value_s = "{...}"
        if err.get("type") == "extra_forbidden":
            key = ".".join(str(p) for p in (*prefix, *loc))
            allowed = _allowed_keys(model, loc[:-1])
            problems[key] = f"{key}: unknown key (value {value_s}); allowed keys here: {', '.join(allowed)}"
            continue
        _, _, used = _walk(model, loc)
        key = ".".join(str(p) for p in (*prefix, *loc[:max(used, 1)])) or "(top level)"
        allowed = _field_range(model, loc)
        msg = err.get("msg", "invalid")
        if key in problems:  # another member of a union refused it too: one line says what each wanted
            problems[key] = problems[key].replace(" (allowed:", f" / {msg} (allowed:", 1)
            continue
        problems[key] = f"{key} = {value_s}: {msg}" + (f" (allowed: {allowed})" if allowed else "")
    return list(problems.values())


def _allowed_keys(model: type[BaseModel], loc: tuple[Any, ...]) -> list[str]:
    current: Any = model
    for part in loc:
        if isinstance(part, int):
            continue
        if isinstance(current, type) and issubclass(current, BaseModel) and part in current.model_fields:
            current = _unwrap_model(current.model_fields[part].annotation)
        else:
            return []
    if isinstance(current, type) and issubclass(current, BaseModel):
        return list(current.model_fields)
    return []
