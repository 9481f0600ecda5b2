"""Errors the CLI maps to exit codes: DeckError -> 2 (bad input), RunError -> 1 (a run that failed)."""

from __future__ import annotations


class SootdemError(Exception):
    """Base class of every error that sootdem reports to the user without a traceback."""

    exit_code = 1


class DeckError(SootdemError):
    """Bad input: a deck, an aggregate file or a command-line value.

    The message names the file, the key (``table.key``) or line, what was wrong and how to fix it.
    """

    exit_code = 2

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None,
                 fix: str | None = None, line: int | None = None):
        self.file = None if file is None else str(file)
        self.key = key
        self.fix = fix
        self.line = line
        self.detail = message
        super().__init__(self.format())

    def format(self) -> str:
        where = []
        if self.file:
            where.append(self.file + (f":{self.line}" if self.line is not None else ""))
        if self.key:
            where.append(self.key)
        head = ": ".join(where)
        text = f"{head}: {self.detail}" if head else self.detail
        if self.fix:
            text += f" (fix: {self.fix})"
        return text


class RunError(SootdemError):
    """A run that started but could not finish (non-finite state, capacity exhausted, ...)."""

    exit_code = 1
