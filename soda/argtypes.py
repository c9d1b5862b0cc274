"""Argument types shared by the ``soda`` command and its experiment subcommands (plumbing)."""

from __future__ import annotations

import argparse


def _int_at_least(text: str, low: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a {what} integer, got '{text}'") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"expected a {what} integer, got {value}")
    return value


def positive_int(text: str) -> int:
    return _int_at_least(text, 1, "positive")


def non_negative_int(text: str) -> int:
    return _int_at_least(text, 0, "non-negative")


HC_STOP_HELP = (
    "the HC step's k-Markov stop: net progress over the window, (f_t - f_{t-c_w}) / c_w < c_stop "
    "(signed, the default), or eq. 3.12 as printed, mean |delta f| < c_stop (abs)"
)


def add_hc_stop(add: object) -> None:
    """``--hc-stop signed|abs`` on a parser (``add`` is its ``add_argument``); None keeps
    each experiment's configured default (``HCParams.stop``)."""
    add("--hc-stop", choices=("signed", "abs"), default=None, help=HC_STOP_HELP)  # type: ignore[operator]
