"""The ``mdh`` command line: argument parsing and printing only."""

from mdh_core.cli.main import build_parser, console_main, main

__all__ = ["build_parser", "console_main", "main"]
