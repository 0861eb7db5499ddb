"""Errors the application reports to the user as one line (the CLI catches these)."""


class RcacError(Exception):
    """Base of the errors that the command line prints as one line and exits non-zero on."""


class MissionError(RcacError, ValueError):
    """A mission file is missing, malformed or out of range."""


class HyperparameterError(RcacError, ValueError):
    """A hyperparameter file or preset is missing, malformed or out of range."""


class GainsFileError(RcacError, ValueError):
    """A gains file is missing, malformed, non-finite or in the wrong units."""


class DivergedError(RcacError):
    """A simulated run left its bounds or produced non-finite numbers."""
