"""The exception the plant models raise on bad input.

:class:`ModelError` subclasses ``ValueError`` so ``except ValueError`` keeps working. It lives in
its own module so every model (target, acoustics, vessel) can share it without importing each
other.
"""

from __future__ import annotations


class ModelError(ValueError):
    """A model was given input it cannot use (wrong shape, non-finite, out of range, a time
    outside the model's horizon): the message says what was wrong and what to do."""
