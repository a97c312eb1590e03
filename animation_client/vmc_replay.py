"""``python -m animation_client.vmc_replay``: a stream or FAP file replayed as VMC, with no window.

The command line itself is :func:`animation_client.output.vmc.main`.
"""

from animation_client.output.vmc import main

if __name__ == "__main__":
    raise SystemExit(main())
