"""Gymnasium wrappers: :class:`SafetyFilter` puts a safety filter in front of an env."""

from .safety_filter import SafetyFilter

__all__ = ["SafetyFilter"]
