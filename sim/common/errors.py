"""One-line error messages: what the commands print for bad input (no traceback, one line)."""

from __future__ import annotations

__all__ = ["one_line", "describe"]


def one_line(error: object) -> str:
    """The text of an exception (or any message) on one line: runs of whitespace, newlines
    included, become single spaces."""
    return " ".join(str(error).split())


def describe(error: BaseException) -> str:
    """"ErrorType: message" of an exception, on one line (`one_line`)."""
    return f"{type(error).__name__}: {one_line(error)}"
