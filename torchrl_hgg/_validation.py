"""Argument checks shared by the package: each error names the bad value and what is allowed."""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum


def check_choice(name: str, value, allowed: Sequence[str]) -> None:
    """Raises a ``ValueError`` naming ``value`` and the allowed ones unless it is one of them.

    Examples:
        >>> check_choice("method", "hgg", ("hgg", "her"))
        >>> check_choice("method", "hggg", ("hgg", "her"))
        Traceback (most recent call last):
        ...
        ValueError: Unknown method 'hggg'; allowed: hgg, her.
    """
    if value not in allowed:
        raise ValueError(f"Unknown {name} {value!r}; allowed: {', '.join(map(str, allowed))}.")


class Choice(str, Enum):
    """A string option: members compare equal to their value, and :meth:`parse`
    turns a string into a member or raises a ``ValueError`` listing the allowed values."""

    @classmethod
    def parse(cls, value, name: str):
        try:
            return cls(value)
        except ValueError:
            check_choice(name, value, [repr(m.value) for m in cls])
            raise


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_positive(name: str, value) -> float:
    if not _is_number(value) or not value > 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}.")
    return float(value)


def check_positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}.")
    return value


def check_unit(name: str, value, *, closed_right: bool = True) -> float:
    """A number in ``[0, 1]`` (or ``[0, 1)`` with ``closed_right=False``)."""
    if not _is_number(value) or not (0 <= value and (value <= 1 if closed_right else value < 1)):
        interval = "[0, 1]" if closed_right else "[0, 1)"
        raise ValueError(f"{name} must be a number in {interval}, got {value!r}.")
    return float(value)
