"""The one error type for what a user can fix.

:class:`UserError` is raised for a problem with what the user gave — a file, an option, an
instruction, the machine's set-up — with a message that names it and says what to do. The
command line prints that message as one line and exits with 2; any other exception is a bug and
shows its traceback (``mi-msdi --debug`` shows one for a ``UserError`` too). The package's own
error types (``PLYError``, ``PriorError``, ``PlanError``, ...) derive from it. It is a
``ValueError``, so code that caught the bad value as one still does.
"""


class UserError(ValueError):
    """A problem with the user's input that the message explains (the CLI: one line, exit 2)."""
