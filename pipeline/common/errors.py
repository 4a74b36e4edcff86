"""Exceptions that carry a user-facing message naming the file or parameter at fault."""

from __future__ import annotations


class HexfdiError(Exception):
    """Base class: every error hexfdi raises on purpose for bad input."""


class ParamError(HexfdiError, ValueError):
    """A parameter (params.yaml, CLI flag or function argument) is invalid.

    ``name`` is the dotted parameter path, e.g. ``simulate.airframe``.
    """

    def __init__(self, name: str, problem: str):
        self.name = name
        self.problem = problem
        super().__init__(f"parameter {name}: {problem}")


class InputFileError(HexfdiError):
    """An input file cannot be used; ``path`` names it, ``reason`` says why."""

    def __init__(self, path: str, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")
