"""The one base of every error a user can cause and fix (a bad flag, task name, file or server
setting). The commands print such an error as one line on stderr and exit with code 2
(`readjax.config.guard`); anything else is a bug and keeps its traceback."""


class UserError(Exception):
    """A mistake in the input; the message says what is wrong and what to do."""
