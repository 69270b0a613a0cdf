"""``python -m mdh_core``: the ``mdh`` command (same as ``python -m mdh_core.cli``)."""

from mdh_core.cli.main import console_main

if __name__ == "__main__":
    console_main()
