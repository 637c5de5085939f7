"""Numbers as the validation report and the command line print them."""

from __future__ import annotations

import math
from typing import SupportsFloat

__all__ = ["pct", "num"]


def pct(x: SupportsFloat | None, digits: int = 1) -> str:
    """``0.0512`` as ``"5.1%"``; None and non-finite values as ``"n/a"``."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{100.0 * float(x):.{digits}f}%"


def num(x: SupportsFloat | None, digits: int = 4) -> str:
    """``x`` to ``digits`` significant digits; None and non-finite values as ``"n/a"``."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{float(x):.{digits}g}"
