"""Small command-line helpers shared by every `python -m` command of the harness."""

from __future__ import annotations

import argparse

__all__ = ["SeedListError", "SeedsAction", "parse_seeds"]


class SeedListError(ValueError):
    """A seed list that is not integers or A..B ranges; str() is the one line to print."""


def parse_seeds(items, *, flag: str = "--seeds") -> list[int]:
    """["0..3", "7", "8,9"] -> [0, 1, 2, 3, 7, 8, 9] (ranges inclusive, order kept, duplicates
    dropped; items may also be ints). Raises SeedListError naming `flag` for anything that is not
    an int >= 0 or an A..B range with A <= B, and for an empty list."""
    out: list[int] = []
    for item in items:
        for part in str(item).replace(",", " ").split():
            try:
                if ".." in part:
                    a, b = (int(x) for x in part.split("..", 1))
                    if a > b:
                        raise ValueError
                    vals = range(a, b + 1)
                else:
                    vals = [int(part)]
            except ValueError:
                raise SeedListError(f"{flag}: {part!r} is not an integer or A..B range") from None
            out.extend(v for v in vals if v not in out)
    if not out or min(out) < 0:
        raise SeedListError(f"{flag}: need at least one seed, all >= 0")
    return out


class SeedsAction(argparse.Action):
    """argparse action for a seed-list option (`nargs="+"` or `"*"`): every token goes through
    `parse_seeds`, so `--seeds 0 1 2`, `--seeds 0,1,2` and `--seeds 0..2` mean the same in every
    command. Stores a tuple; an empty list (nargs="*") stores (). A bad token is a one-line
    argparse error naming the flag."""

    def __call__(self, parser, namespace, values, option_string=None):
        tokens = values if isinstance(values, list) else [values]
        try:
            seeds = tuple(parse_seeds(tokens, flag=option_string or self.dest)) if tokens else ()
        except SeedListError as e:
            parser.error(str(e))
        setattr(namespace, self.dest, seeds)
