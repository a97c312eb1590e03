"""The benchmarks' name for the child-process helpers (animation_client.demo.processes)."""

from animation_client.demo.processes import ROOT, Proc, StartError, read_dump, start_daemon, wait_listening

__all__ = ["ROOT", "Proc", "StartError", "read_dump", "start_daemon", "wait_listening"]
