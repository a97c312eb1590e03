"""``python -m animation_client.vmc``: replay a stream or FAP file as VMC (see :mod:`animation_client.output.avatar_sinks`)."""

from animation_client.cli import replay_vmc_main as main

if __name__ == "__main__":
    raise SystemExit(main())
