"""Seed lists on the command line, shared by every `python -m` command of the harness.

`--seeds 0..3 7 8,9` means [0, 1, 2, 3, 7, 8, 9]. Every seed is an integer in 0..MAX_SEED (SUMO's
`--seed` is a C int) and one command takes at most MAX_SEEDS of them; both bounds are checked
before a range is expanded, so `0..999999999` is refused at once instead of filling memory.
"""

from __future__ import annotations

import argparse
import re

__all__ = ["MAX_SEED", "MAX_SEEDS", "SeedListError", "SeedsAction", "parse_seeds"]

MAX_SEED = 2**31 - 1   # SUMO's --seed is a C int
MAX_SEEDS = 10_000     # seeds in one command (each is a shard, a run or an episode)

_INT = re.compile(r"[0-9]{1,10}")                 # more digits than MAX_SEED has: out of range
_RANGE = re.compile(r"([0-9]{1,10})\.\.([0-9]{1,10})")


class SeedListError(ValueError):
    """A seed list that is not integers or A..B ranges; str() is the one line to print."""


def _shown(text: str) -> str:
    """`text` quoted for a message, shortened when long."""
    return repr(text if len(text) <= 40 else text[:37] + "...")


def _pieces(items, flag: str) -> list[str]:
    """The comma- and space-separated pieces of `items`; an empty piece ('0,,1', '0,') is an
    error."""
    out = []
    for item in items:
        for word in str(item).split():
            pieces = word.split(",")
            if "" in pieces:
                raise SeedListError(f"{flag}: empty item in {_shown(word)} (two commas in a "
                                    "row, or one at either end)")
            out += pieces
    return out


def _bounds(piece: str, flag: str) -> tuple[int, int]:
    """(first, last) seed of one piece ('7' or 'A..B'), both checked against 0..MAX_SEED."""
    m = _RANGE.fullmatch(piece) or _INT.fullmatch(piece)
    if m is None:
        if re.fullmatch(r"-?[0-9]+(\.\.-?[0-9]+)?", piece):
            raise SeedListError(f"{flag}: seeds must be in 0..{MAX_SEED}, got {_shown(piece)}")
        raise SeedListError(f"{flag}: {_shown(piece)} is not an integer or A..B range")
    a, b = (int(g) for g in m.groups()) if m.re is _RANGE else (int(piece),) * 2
    if max(a, b) > MAX_SEED:
        raise SeedListError(f"{flag}: seeds must be in 0..{MAX_SEED}, got {_shown(piece)}")
    if a > b:
        raise SeedListError(f"{flag}: range {_shown(piece)} needs A <= B")
    return a, b


def parse_seeds(items, *, flag: str = "--seeds") -> list[int]:
    """["0..3", "7", "8,9"] -> [0, 1, 2, 3, 7, 8, 9] (ranges inclusive, order kept, duplicates
    dropped; items may also be ints). Linear in the number of seeds.

    Raises SeedListError (one line naming `flag`) for an empty list or an empty item ('0,,1'),
    anything that is not an integer or an A..B range with A <= B, a seed outside 0..MAX_SEED,
    and more than MAX_SEEDS seeds in all, repeats counted (checked before a range is
    expanded)."""
    seen: dict[int, None] = {}
    total = 0
    for piece in _pieces(items, flag):
        a, b = _bounds(piece, flag)
        total += b - a + 1
        if total > MAX_SEEDS:  # before expanding: `0..999999999` is refused at once
            raise SeedListError(f"{flag}: at most {MAX_SEEDS} seeds per command (repeats "
                                f"counted), got more at {_shown(piece)}")
        seen.update(dict.fromkeys(range(a, b + 1)))
    if not seen:
        raise SeedListError(f"{flag}: need at least one seed")
    return list(seen)


class SeedsAction(argparse.Action):
    """argparse action for a seed-list option (`nargs="+"` or `"*"`): every token goes through
    `parse_seeds`, so `--seeds 0 1 2`, `--seeds 0,1,2` and `--seeds 0..2` mean the same in every
    command. Stores a tuple; an empty list (nargs="*") stores (). A bad token is a one-line
    argparse error naming the flag (exit status 2)."""

    def __call__(self, parser, namespace, values, option_string=None):
        tokens = values if isinstance(values, list) else [values]
        try:
            seeds = tuple(parse_seeds(tokens, flag=option_string or self.dest)) if tokens else ()
        except SeedListError as e:
            parser.error(str(e))
        setattr(namespace, self.dest, seeds)
