"""The package's exceptions, for callers that want to catch them by kind.

Each also derives from the built-in exception the package raised for the case before, so
``except ValueError`` (and ``except ImportError`` for :class:`SolverNotFound`) still catches
it.
"""

from __future__ import annotations


class SafeEnvsError(Exception):
    """Base of the exceptions safe_envs defines."""


class SolverNotFound(SafeEnvsError, ValueError, ImportError):
    """The QP backend asked for is not installed (the message lists those that are)."""
