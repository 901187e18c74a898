"""The one range and choice check of the `tracker` package, with one message format: key, value, what is allowed.

A range is stated as a constrained type (``Annotated[float, Field(ge=lo, le=hi)]``, strict: no '5', no True,
no NaN) that pydantic validates; the tracker's frozen dataclasses (tracking step, model, training) call these.
"""
from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache
from typing import Annotated

from pydantic import Field, TypeAdapter, ValidationError


@lru_cache(maxsize=256)
def _bounded(lo: float, hi: float, integer: bool) -> TypeAdapter[float]:
    number = int if integer else float
    return TypeAdapter(Annotated[number, Field(ge=lo, le=hi, strict=True, allow_inf_nan=False)])


def _bound(value: float, integer: bool) -> str:
    return str(int(value)) if integer and float(value).is_integer() else str(value)


def check_number(key: str, value: object, lo: float, hi: float, error: type[Exception], *,
                 integer: bool = False) -> float:
    """`value` as float (int with `integer`) when it is a finite number in [lo, hi]; else `error` saying
    ``{key}={value!r} is out of range; allowed <a number | an integer> in {lo}..{hi}``."""
    try:
        return _bounded(lo, hi, integer).validate_python(value)
    except ValidationError:
        kind = "an integer" if integer else "a number"
        raise error(f"{key}={value!r} is out of range; allowed {kind} in {_bound(lo, integer)}..{_bound(hi, integer)}"
                    ) from None


def check_choice(key: str, value: object, allowed: Iterable[object], error: type[Exception]) -> None:
    """`error` saying ``{key}={value!r} is not allowed; allowed one of [...]`` unless `value` is one of `allowed`
    (of the same type: 1 is not True, 3.0 is not 3)."""
    options = list(allowed)
    if not any(type(value) is type(option) and value == option for option in options):
        raise error(f"{key}={value!r} is not allowed; allowed one of {options}")


__all__ = ["check_choice", "check_number"]
