"""One error type for bad user input: it always names the file and the field."""

from __future__ import annotations

from pathlib import Path


class BenchError(Exception):
    """A user-facing error rendered as one line: ``<file>: <field>: <message>``.

    The CLI catches it, prints the line to stderr and exits with status 2, having written nothing.
    """

    def __init__(self, message: str, file: str | Path | None = None, field: str | None = None) -> None:
        self.file = str(file) if file is not None else None
        self.field = field
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [p for p in (self.file, self.field) if p]
        return ": ".join([*parts, self.message])
