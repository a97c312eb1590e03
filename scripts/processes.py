"""The benchmarks' name for the child-process helpers, which live in facecast_common.processes."""

from facecast_common.processes import ROOT, Proc, StartError, read_dump, start_daemon, wait_listening

__all__ = ["ROOT", "Proc", "StartError", "read_dump", "start_daemon", "wait_listening"]
