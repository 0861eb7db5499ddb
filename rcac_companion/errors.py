"""Errors the application reports to the user as one line (the CLI catches these)."""

import re
from enum import Enum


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


class UnknownChoiceError(RcacError, ValueError):
    """A text option is none of its choices."""


class Choice(Enum):
    """An enum read from a text option (a file field or a CLI value) by :meth:`parse`."""

    @classmethod
    def parse(cls, value: str):
        """The member whose value is ``value``; :class:`UnknownChoiceError` naming the option
        (the class name in snake case: ThrustMode -> thrust_mode) and the choices."""
        try:
            return cls(value)
        except ValueError:
            option = re.sub(r"(?<!^)(?=[A-Z])", "_", cls.__name__).lower()
            choices = ", ".join(m.value for m in cls)
            raise UnknownChoiceError(f"unknown {option} {value!r}; choices: {choices}") from None
