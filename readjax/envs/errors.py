"""Errors shared by every task's text interface."""

from readjax.errors import UserError


class ParseError(ValueError):
    """LLM text that is not a valid action; the message says exactly what is wrong, so it can
    be fed back to the LLM as RoCo's environment feedback."""


class UnknownTaskError(UserError, KeyError):
    """A task name that is not registered; the message lists the valid names."""

    def __str__(self):  # KeyError would quote the message
        return str(self.args[0])
