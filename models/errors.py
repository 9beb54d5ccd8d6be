"""The root of every exception mpc-track raises on purpose, and the plant models' own.

The root lives in the bottom layer so that every layer can derive from it without importing a
higher one: ``except MpcTrackError`` catches every error the project raises on purpose (the CLI
turns exactly those into a one-line message); anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class MpcTrackError(Exception):
    """Base class of every error raised by mpc-track on purpose."""


class ModelError(MpcTrackError, ValueError):
    """A model was given input it cannot use (wrong shape, non-finite, out of range, a time
    outside the model's horizon): the message says what was wrong and what to do.

    It subclasses ``ValueError`` too, so ``except ValueError`` keeps working."""
