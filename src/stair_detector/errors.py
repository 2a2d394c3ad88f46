"""The root of the package's exceptions: callers catch this one to report any bad input."""


class StairDetectorError(Exception):
    """Bad input, configuration or data: the message is one readable line for the user."""
