"""``python -m animation_client.vmc``: replay a stream or FAP file as VMC (see :mod:`animation_client.output.vmc`)."""

from animation_client.output.vmc import main

if __name__ == "__main__":
    raise SystemExit(main())
