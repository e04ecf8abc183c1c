"""The one exception type for a user's mistake.

A wrong scenario file, a bad log, an out-of-range option or operator request:
the ``patrol`` command and every process print ``str(exc)`` as one line and
exit with status 2. Anything else that escapes is a bug and is a traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """A mistake of the user's; str() is one line naming the problem."""
