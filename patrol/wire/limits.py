"""Bounds on a TOML or JSON text, checked before it is parsed.

A parser given a 5000-digit integer raises ValueError (Python's limit on the digits of an
int), and 10,000 nested brackets exhaust its recursion (RecursionError): neither is the
one-line error a user's mistake deserves, and both cost work before they fail. ``check``
reads the text once with a small tokenizer that skips strings and comments, and refuses
a text larger than ``MAX_BYTES``, nested deeper than ``MAX_DEPTH`` brackets, or holding a
run of more than ``MAX_DIGITS`` digits, naming the line. The bounds are far beyond any
scenario (a 100 x 100 grid of waypoints in JSON is a few hundred kB, nests 5 deep, and
no number of the wire needs more than 20 digits).
"""

from __future__ import annotations

import re

MAX_BYTES = 4 << 20  # [bytes]
MAX_DEPTH = 32  # brackets ([ and {) open at once
MAX_DIGITS = 64  # digits (and TOML's _ separators) in one run

_TOKENS = re.compile(
    r'"""(?:[^\\]|\\.)*?"""'  # TOML multi-line basic string
    r"|'''.*?'''"  # TOML multi-line literal string
    r'|"(?:[^"\\\n]|\\.)*"'  # basic (and JSON) string
    r"|'[^'\n]*'"  # TOML literal string
    r"|#[^\n]*"  # TOML comment
    r"|[0-9_]+"  # a run of digits
    r"|[\[\]{}]"  # a bracket
    r"|\n",
    re.DOTALL,
)


class LimitError(ValueError):
    """A text beyond one of the bounds; str() is one line."""


def check(data: bytes) -> None:
    """LimitError unless `data` is within the bounds (module docstring)."""
    if len(data) > MAX_BYTES:
        raise LimitError(f"{len(data)} bytes, more than the {MAX_BYTES} a file may have")
    text = data.decode("utf-8", "replace")
    depth, line = 0, 1
    for m in _TOKENS.finditer(text):
        tok = m.group()
        first = tok[0]
        if first in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                raise LimitError(f"line {line}: nested deeper than {MAX_DEPTH} brackets")
        elif first in "]}":
            depth = max(0, depth - 1)
        elif (first.isdigit() or first == "_") and len(tok) > MAX_DIGITS:
            n = len(tok)
            raise LimitError(f"line {line}: a number of {n} digits (at most {MAX_DIGITS})")
        line += tok.count("\n")
