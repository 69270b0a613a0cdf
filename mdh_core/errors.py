"""Errors that the command line turns into one-line messages and exit code 2."""


class MdhError(Exception):
    """Bad input or an impossible request: the message is one line, for a person.

    The message names the file, row, camera or target concerned and what is wrong.
    The command line prints ``mdh: error: <message>`` and exits with code 2.
    """

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


class MdhInputError(MdhError):
    """A file is missing, unreadable, or its content is invalid."""


class MdhGeometryError(MdhError):
    """The geometry cannot give an answer: too few points, degenerate (collinear) layout."""


def did_you_mean(name, allowed):
    """``" (did you mean 'x'?)"`` for the entry of ``allowed`` closest to ``name``, else ``""``.

    Parameters
    ----------
    name : object
        The unknown key or value as written (only a string gets a suggestion).
    allowed : iterable of str
        The accepted keys or values.

    Returns
    -------
    str
        To append to a one-line message; closeness is :func:`difflib.get_close_matches`'s
        (ratio >= 0.6: one edit of a name of three or more letters always qualifies).
    """
    import difflib

    if not isinstance(name, str):
        return ""
    close = difflib.get_close_matches(name, [str(a) for a in allowed], n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def unknown_names(names, allowed):
    """``"a (did you mean 'b'?), c"``: the unknown ``names``, sorted, each with its suggestion."""
    return ", ".join(f"{n}{did_you_mean(n, allowed)}" for n in sorted(names, key=str))
