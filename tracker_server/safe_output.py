"""The daemon's and the commands' outputs: :mod:`facecast_common.safe_output`, used under its old name."""

from facecast_common.safe_output import OutputRefused, PendingOutput, check_distinct, same_file, write_atomic

__all__ = ["OutputRefused", "PendingOutput", "check_distinct", "same_file", "write_atomic"]
