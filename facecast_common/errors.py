"""The errors a user can fix, shared by every command of the tracker and the client.

Both commands print these as one line on stderr (``tracker-server: ...``,
``animation-client: ...``) and exit with status 2; nothing else reaches the user as a
traceback. The wire protocol keeps its own root, :class:`protocol.errors.ProtocolError`,
because a peer's bad bytes are counted and dropped rather than shown.
"""

from __future__ import annotations


class UserError(Exception):
    """A problem the user can fix (a bad option, a missing file or camera); said in one line."""


class ConfigError(UserError, ValueError):
    """A settings file that cannot be used; the message names the file, the key and the fix."""
