"""What a number must be to mean something (a time step, a gap, a count): one rule per meaning,
shared by the command line and params.yaml."""

from __future__ import annotations

import math
from dataclasses import dataclass

from natproj_core.common.errors import InputError


@dataclass(frozen=True)
class Range:
    integer: bool = False
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def __str__(self) -> str:
        what = "an integer" if self.integer else "a finite number"
        if self.low is not None and self.high is not None:
            return f"{what} in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"
        if self.low is not None:
            return f"{what} {'>' if self.low_open else '>='} {self.low:g}"
        if self.high is not None:
            return f"{what} {'<' if self.high_open else '<='} {self.high:g}"
        return what

    def check(self, value, name: str, text: bool = True):
        """`value` as an int or float if it is one in range; an InputError naming `name` if not.
        Strings are parsed when `text` (the command line's); where values come typed (params.yaml,
        a library call) a string is no number. A bool, a fractional integer, NaN or inf are not
        numbers here."""
        number = value
        if isinstance(value, str) and not text:
            raise InputError(f"{name}: {value!r} is not {self}")
        if isinstance(value, str):
            try:
                number = int(value) if self.integer else float(value)
            except ValueError:
                raise InputError(f"{name}: {value!r} is not {self}") from None
        if isinstance(number, bool) or not isinstance(number, (int, float)):
            raise InputError(f"{name}: {value!r} is not {self}")
        if self.integer and (isinstance(number, float) and not number.is_integer()):
            raise InputError(f"{name}: {value!r} is not {self}")
        if not math.isfinite(number):
            raise InputError(f"{name}: {value!r} is not {self}")
        low, high = self.low, self.high
        if (low is not None and (number <= low if self.low_open else number < low)) or \
                (high is not None and (number >= high if self.high_open else number > high)):
            raise InputError(f"{name}: {value!r} is not {self}")
        return int(number) if self.integer else float(number)


POSITIVE = Range(low=0.0, low_open=True)
NON_NEGATIVE = Range(low=0.0)
COUNT = Range(integer=True, low=1)
INDEX = Range(integer=True, low=0)
ANY_INT = Range(integer=True)
GAP = Range(low=0.0, high=1.0, high_open=True)
FINITE = Range()
