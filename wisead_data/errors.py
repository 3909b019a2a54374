"""Named exceptions. Each message says what was expected, what was found, and the fix.

The CLI prints `Error: <message>` on one line to stderr and exits with `exit_code`.
"""

from __future__ import annotations


class WiseadError(Exception):
    """Base of every error a user can cause and fix."""

    exit_code = 1


class UsageError(WiseadError):
    """A command line that cannot work (unknown source, option for another source, ...)."""

    exit_code = 2


class RawLayoutError(WiseadError):
    """The raw release is not where or not in the layout the source expects."""


class AnnotationError(WiseadError):
    """An annotation file is unreadable or lacks required columns or keys (the whole file)."""


class TemplateError(WiseadError):
    """A template file is missing or malformed."""


class ResumeError(WiseadError):
    """A resumed build whose config or plan differs from the saved one."""


class CorpusError(WiseadError):
    """A corpus folder that is missing, unfinished or inconsistent."""


class WaypointParseError(WiseadError, ValueError):
    """Waypoint text that does not hold exactly the expected number of finite (x, y) pairs."""
