"""The operator's errors: what the `hil` command prints as one line instead of a traceback."""


class UserError(Exception):
    """An error the user can fix (a bad name, a missing file, a busy port), shown as one line, exit 2."""
