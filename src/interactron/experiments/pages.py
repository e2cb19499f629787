"""Tables kept on a docs page between two markers, made from results rather than typed.

An experiment that owns a table (``levers``, ``worlds``) makes it from its results;
``--write PAGE`` puts it between the page's markers, and a test checks that the page holds
what the results make.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from interactron.stats import points


def signed(x: float) -> str:
    """``+1.2`` / ``−0.3`` (the typographic minus of the pages); ``0.0`` for a value that
    rounds to zero (:func:`interactron.stats.points`)."""
    return points(x).replace("-", "−")


def between(page: str, begin: str, end: str) -> str:
    """The text between the page's markers (refused when a marker is missing)."""
    if begin not in page or end not in page:
        raise ValueError(f"the page has no table between {begin!r} and {end!r}")
    return page.split(begin, 1)[1].split(end, 1)[0].strip("\n") + "\n"


def with_between(page: str, begin: str, end: str, made: str) -> str:
    """``page`` with the text between its markers replaced by ``made``."""
    between(page, begin, end)
    head, rest = page.split(begin, 1)
    return f"{head}{begin}\n{made}{end}{rest.split(end, 1)[1]}"


def print_or_write(ap: argparse.ArgumentParser, page: Path | None, begin: str, end: str,
                   make: Callable[[], str]) -> None:
    """Print the table ``make`` builds, or put it on ``page`` between the markers."""
    made = make()
    if page is None:
        print(made, end="")
        return
    try:
        page.write_text(with_between(page.read_text(), begin, end, made))
    except (OSError, ValueError) as e:
        ap.error(f"{page}: {e}")
    print(f"wrote {page}")
