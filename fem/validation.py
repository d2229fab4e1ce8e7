"""Field checks shared by the records: every message names the field, the value and what is allowed."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping
from typing import Any


def check_choice(record: str, field: str, value: Any, allowed: Iterable[str]) -> str:
    allowed = tuple(allowed)
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{record}.{field}: got {value!r}; allowed: {', '.join(map(repr, allowed))}")
    return value


def check_number(
    record: str,
    field: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
) -> float:
    """Return ``value`` as float (or int) if it is a finite number within the bounds, else raise."""
    kind = "an integer" if integer else "a number"
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or (integer and not float(value).is_integer()):
        raise TypeError(f"{record}.{field}: got {value!r} ({type(value).__name__}); expected {kind}")
    value = int(value) if integer else float(value)
    if not math.isfinite(value):
        raise ValueError(f"{record}.{field}: got {value!r}; expected a finite number")
    lo = "(" if low_open else "["
    hi = ")" if high_open else "]"
    span = f"{lo}{'-inf' if low is None else low}, {'inf' if high is None else high}{hi}"
    if low is not None and (value < low or (low_open and value == low)):
        raise ValueError(f"{record}.{field}: got {value!r}; allowed range {span}")
    if high is not None and (value > high or (high_open and value == high)):
        raise ValueError(f"{record}.{field}: got {value!r}; allowed range {span}")
    return value


def check_known_fields(record: str, data: Mapping[str, Any], known: Iterable[str]) -> None:
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ValueError(f"{record}: unknown field(s) {', '.join(unknown)}; known fields: {', '.join(sorted(known))}")


def check_schema(record: str, data: Mapping[str, Any], version: int) -> None:
    found = data.get("schema_version", version)
    if found != version:
        raise ValueError(f"{record}.schema_version: got {found!r}; this version reads schema {version}")
