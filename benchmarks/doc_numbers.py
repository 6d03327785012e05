"""How many numbers each docs page prints to five or more significant digits.

    python benchmarks/doc_numbers.py [PAGE ...] [--digits 5] [--show]

One row per page (default: every ``docs/*.md``): its line count, the count of
decimal numbers given to ``--digits`` or more significant digits, and the count
of integers with as many. ``--show`` lists the numbers of each page.

What counts as a number and how its digits are counted:

- A *decimal* has a decimal point (``0.0100982``, ``2.785``, ``12 345.6``) and
  optionally an exponent (``1.2345e-3``). Its significant digits run from its
  first non-zero digit to its last digit, trailing zeros included: they were
  printed, so they claim precision. ``0.0100982`` has 6, ``0.07300`` has 4,
  ``1.2345e-3`` has 5.
- An *integer* has no decimal point (``23 570``, ``2 560``, ``10000``, ``2026``).
  Integers are counts, sizes, seeds, step numbers and years far more often than
  measurements, so they are reported in a column of their own and not in the
  headline count. Their significant digits run from the first to the last
  non-zero digit: ``10000`` and ``2 560`` have 1 and 3, ``23 570`` has 4,
  ``41 662`` has 5.
- Digits grouped by thousands with a space, a no-break space or a thin space
  (``12 345``, the style of these docs) are one number.
- Fenced code blocks and inline code spans are skipped: they hold commands,
  config keys and paths (``--dt 0.002``, ``alpha = 0.8``), not results. So are
  link targets and HTML comments.
- A digit run that touches a letter, underscore or another digit group
  (``2cc7d72``, ``x64``, ``rk4``, ``ecdf-2link``) is part of a name, not a number.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GROUP = "[ \u00a0\u2009\u202f]"  # space, no-break space, thin space, narrow no-break space
NUMBER = re.compile(
    rf"(?<![\w.#])(\d{{1,3}}(?:{GROUP}\d{{3}})+(?!\d)|\d+)(\.\d+)?([eE][-+]?\d+)?(?![\w])"
)
FENCE = re.compile(r"^\s*(```|~~~)")
INLINE = re.compile(r"`[^`]*`|<!--.*?-->|\]\([^)]*\)", re.S)


def significant(integer: str, fraction: str | None) -> int:
    """Significant digits of a number printed as ``integer[.fraction]``."""
    digits = re.sub(r"\D", "", integer) + (fraction or "")[1:]
    digits = digits.lstrip("0")
    if fraction is None:
        digits = digits.rstrip("0")
    return len(digits)


def prose(text: str) -> list[str]:
    """The page's lines outside fenced code blocks, inline code, links and comments."""
    lines, fenced = [], False
    for line in text.splitlines():
        if FENCE.match(line):
            fenced = not fenced
        elif not fenced:
            lines.append(line)
    return INLINE.sub(" ; ", "\n".join(lines)).splitlines()


def numbers(text: str, digits: int) -> tuple[list[str], list[str]]:
    """The page's decimals and integers with at least ``digits`` significant digits."""
    decimals, integers = [], []
    for line in prose(text):
        for m in NUMBER.finditer(line):
            if significant(m.group(1), m.group(2)) >= digits:
                (integers if m.group(2) is None else decimals).append(m.group(0))
    return decimals, integers


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("pages", nargs="*", type=Path, help="markdown files (default docs/*.md)")
    ap.add_argument("--digits", type=int, default=5, help="significant digits counted (default 5)")
    ap.add_argument("--show", action="store_true", help="list each page's numbers")
    args = ap.parse_args()
    pages = args.pages or sorted((ROOT / "docs").glob("*.md"))
    d = args.digits
    print(f"| page | lines | decimals, {d}+ significant digits | integers, {d}+ |")
    print("|---|---|---|---|")
    total = [0, 0, 0]
    for page in pages:
        text = page.read_text(encoding="utf-8")
        decimals, integers = numbers(text, d)
        row = [len(text.splitlines()), len(decimals), len(integers)]
        total = [a + b for a, b in zip(total, row, strict=True)]
        name = page.relative_to(ROOT) if page.is_absolute() else page
        print(f"| {name} | " + " | ".join(map(str, row)) + " |")
        if args.show and (decimals or integers):
            print(f"<!-- {name}: {' '.join(decimals)} | {' '.join(integers)} -->")
    print("| total | " + " | ".join(map(str, total)) + " |")


if __name__ == "__main__":
    main()
