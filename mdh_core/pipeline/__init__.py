"""The in-memory stages of a case (track -> solve -> distance -> show), run, validate."""
