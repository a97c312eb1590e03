"""``python -m animation_client.vmc_replay``: a stream or FAP file replayed as VMC, with no window.

The command line itself is :func:`animation_client.cli.replay_vmc_main` (the sinks are
:mod:`animation_client.output.avatar_sinks`).
"""

from animation_client.cli import replay_vmc_main as main

if __name__ == "__main__":
    raise SystemExit(main())
