"""The one way every config dataclass checks its values in `__post_init__` (policy, sampling, dataset,
training and robot configs).

Each checker takes the config's name (the owner: `TrainConfig`, `dataset 'recon'`), the key and the
value, returns the value converted to its type and otherwise raises one message shape, which names the
key, the value found and what is expected:

    ValueError("<owner>: <key>=<value> is invalid; expected <what>")
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterable, NoReturn


def fail(owner: str, key: str, value: Any, expected: str) -> NoReturn:
    """Raise the config error for `key`."""
    raise ValueError(f"{owner}: {key}={value!r} is invalid; expected {expected}")


def integer(owner: str, key: str, value: Any, minimum: int | None = None) -> int:
    """An int (not a bool), at least `minimum` when given."""
    if isinstance(value, bool) or not isinstance(value, int) or (minimum is not None and value < minimum):
        fail(owner, key, value, "an integer" if minimum is None else f"an integer >= {minimum}")
    return value


def number(owner: str, key: str, value: Any, minimum: float | None = None, maximum: float | None = None,
           positive: bool = False) -> float:
    """A finite float in [minimum, maximum] (and > 0 with `positive`).

    PyYAML reads `1e-4` (no dot) as a string, so numeric strings are accepted.
    """
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            fail(owner, key, value, "a number")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        fail(owner, key, value, "a finite number")
    if positive and value <= 0:
        fail(owner, key, value, "a positive number")
    if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        fail(owner, key, value, f"a number in [{minimum}, {maximum}]")
    return float(value)


def boolean(owner: str, key: str, value: Any) -> bool:
    if not isinstance(value, bool):
        fail(owner, key, value, "true or false")
    return value


def choice(owner: str, key: str, value: Any, choices: Iterable[Any], note: str = "") -> Any:
    """One of `choices`; `note` says why the others are not (printed after the list)."""
    choices = tuple(choices)
    if value not in choices:
        fail(owner, key, value, f"one of {choices}" + (f" {note}" if note else ""))
    return value


def optional_path(owner: str, key: str, value: Any, what: str = "a path") -> str | Path | None:
    if value is not None and not isinstance(value, (str, Path)):
        fail(owner, key, value, f"{what} or null")
    return value
