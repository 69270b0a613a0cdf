"""argparse value types shared by the verbs (one place, so the verb modules need not import cli.main)."""

from __future__ import annotations

import argparse


def positive_int(text):
    """argparse type: an integer >= 1 (the message names the option through argparse)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer (got {text!r})") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer (got {text!r})")
    return value
