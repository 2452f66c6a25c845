"""The one exception type for user errors.

Anything the user can fix (a missing file, a malformed intrinsics file, a video with too few frames, weights of the
wrong kind) raises :class:`DlnetError`. The CLI prints its message as a single line on stderr and exits with code 2;
a traceback is shown only with ``dlnet --debug``.
"""


class DlnetError(Exception):
    """A user error: the message is one line that says what is wrong and, where possible, how to fix it."""
