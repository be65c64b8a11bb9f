"""Command-line pieces shared by ``rover-iba`` and ``rover-iba-fleet``: a coordinate pair.

A goal south or west of the origin, or any southern latitude, starts with a minus sign
(``--goal-latlon -35.36,149.16``). argparse takes such a word for an option unless it is a plain
negative number, so a parser that reads pairs is told that pairs are numbers too.
"""

from __future__ import annotations

import argparse
import math
import re

NEGATIVE_NUMBER_OR_PAIR = re.compile(r"^-\d+$|^-\d*\.\d+$|^-[\d.]+(e-?\d+)?,\s*-?[\d.]+(e-?\d+)?$")


def pair(text: str) -> tuple[float, float]:
    """``A,B`` as two finite floats (spaces allowed)."""
    try:
        a, b = (float(p) for p in text.replace(" ", "").split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two numbers A,B, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)) or max(abs(a), abs(b)) >= 1e7:
        raise argparse.ArgumentTypeError(f"expected two finite numbers, got {text!r}")
    return a, b


def accept_negative_pairs(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Let ``parser`` (and the sub-parsers made from it afterwards) take ``-35.3,149.1`` as a value.

    argparse decides "option or value" with its ``_negative_number_matcher``; there is no public
    switch for it. The parser must have no option that itself looks like a negative number."""
    parser._negative_number_matcher = NEGATIVE_NUMBER_OR_PAIR
    return parser
