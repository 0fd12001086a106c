"""JSON for other programs on stdout: one strict document per line (``maggie_hw.jsontext``)."""

from __future__ import annotations

import sys
from typing import Any, TextIO

from maggie_hw.jsontext import finite, strict_dumps

__all__ = ["finite", "print_json"]


def print_json(value: Any, out: TextIO | None = None) -> None:
    """One line of strict JSON on ``out`` (stdout), flushed."""
    out = out or sys.stdout
    out.write(strict_dumps(value) + "\n")
    out.flush()
