"""Command-line value types shared by ``python -m sitl`` and ``python -m companion``."""

import argparse


def whole_number(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None


def seed(text: str) -> int:
    """A seed: a whole number >= 0 (numpy's SeedSequence takes no negative one)."""
    value = whole_number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is negative: a seed is a whole number >= 0")
    return value


def mavlink_id(text: str) -> int:
    """A MAVLink system or component id, 1..255."""
    value = whole_number(text)
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"{value} outside 1..255")
    return value


def positive_seconds(text: str) -> float:
    """A duration in seconds: a finite number > 0 (at most a day)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not 0.0 < value <= 86_400.0:
        raise argparse.ArgumentTypeError(f"{text} outside (0, 86400] s")
    return value
