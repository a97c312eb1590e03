"""What the tracker daemon and the animation client share that is not the wire protocol.

:mod:`facecast_common.errors` holds the two errors a user sees as one line: a problem with
how a command was run (:class:`~facecast_common.errors.UserError`) and a settings file that
cannot be used (:class:`~facecast_common.errors.ConfigError`).
"""
