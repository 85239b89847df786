"""Work for the executor tests, light to import in a worker: an item that kills its worker."""

import os

KILLER = 3


def square(x: int) -> int:
    """``x * x``; the process taking :data:`KILLER` exits at once, as a crashed worker does."""
    if x == KILLER:
        os._exit(7)
    return x * x


def nothing() -> None:
    """Set-up with nothing to load."""
