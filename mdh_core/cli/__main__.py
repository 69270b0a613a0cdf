"""``python -m mdh_core.cli``: the ``mdh`` command."""

from mdh_core.cli.main import console_main

if __name__ == "__main__":
    console_main()
