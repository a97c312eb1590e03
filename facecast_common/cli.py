"""Command-line pieces both applications share: the NATS broker credential options.

``tracker-server serve --publish``, ``tracker-server web-link`` and
``animation-client --connect nats://...`` take the same credential flags and
read them the same way. Secrets come from files (never from the command line,
where every local user can read them in the process list), or from the URL's
``user:password`` part for quick tests. What the layers below get is a
:class:`protocol.rooms.NatsCredentials`, already read and checked.
"""

from __future__ import annotations

from protocol.rooms import NatsCredentials, RoomError, RoomUrl

__all__ = ["CREDENTIAL_FLAGS", "add_nats_arguments", "nats_credentials", "nats_credentials_of"]

# attribute name -> flag, in the order the flags are reported
CREDENTIAL_FLAGS = {
    "nats_user": "--nats-user",
    "nats_password_file": "--nats-password-file",
    "nats_token_file": "--nats-token-file",
    "nats_creds": "--nats-creds",
    "nats_nkey": "--nats-nkey",
}


def add_nats_arguments(parser) -> None:
    """Add the broker credential options (user, password, token, creds files) to ``parser``."""
    g = parser.add_argument_group("NATS broker credentials (docs/security.md)")
    g.add_argument(
        "--nats-user", metavar="USER", help="broker user name (password from --nats-password-file)"
    )
    g.add_argument("--nats-password-file", metavar="FILE", help="file holding the broker password")
    g.add_argument("--nats-token-file", metavar="FILE", help="file holding a broker token")
    g.add_argument(
        "--nats-creds",
        metavar="FILE",
        help="NATS credentials file (user JWT and nkey seed, as written by nsc)",
    )
    g.add_argument("--nats-nkey", metavar="FILE", help="file holding a user nkey seed (SU...)")


def _read_secret(option: str, path: str) -> str:
    try:
        with open(path, "rb") as f:
            data = f.read(65537)
    except OSError as e:
        raise RoomError(f"{option} {path}: cannot read it ({e.strerror})") from None
    try:
        text = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise RoomError(f"{option} {path}: not a text file") from None
    if not text or len(data) > 65536:
        raise RoomError(
            f"{option} {path}: {'empty' if not text else 'too large'}; put the secret in it on one line"
        )
    return text


def nats_credentials(
    url: RoomUrl,
    *,
    user: str | None = None,
    password_file: str | None = None,
    token_file: str | None = None,
    creds: str | None = None,
    nkey: str | None = None,
) -> NatsCredentials:
    """The credentials the flags name, their files read and checked; RoomError naming the flag."""
    given = [
        n
        for n, v in (
            ("--nats-user", user or password_file),
            ("--nats-token-file", token_file),
            ("--nats-creds", creds),
            ("--nats-nkey", nkey),
        )
        if v
    ]
    if url.user and given:
        raise RoomError(f"the URL names a user and {given[0]} was given too: use one of them")
    if len(given) > 1:
        raise RoomError(f"{given[0]} and {given[1]} exclude each other: give one kind of broker credential")
    if url.user is not None:
        return NatsCredentials()  # the URL's own user:password (protocol.rooms.connect_options)
    if user or password_file:
        if not (user and password_file):
            raise RoomError("--nats-user and --nats-password-file go together")
        return NatsCredentials(user=user, password=_read_secret("--nats-password-file", password_file))
    if token_file:
        return NatsCredentials(token=_read_secret("--nats-token-file", token_file))
    if creds:
        text = _read_secret("--nats-creds", creds)
        if "BEGIN NATS USER JWT" not in text or "BEGIN USER NKEY SEED" not in text:
            raise RoomError(
                f"--nats-creds {creds}: not a NATS credentials file (it needs the "
                "user JWT and the nkey seed blocks nsc writes)"
            )
        return NatsCredentials(creds_file=creds)
    if nkey:
        seed = _read_secret("--nats-nkey", nkey)
        if not seed.startswith("SU"):
            raise RoomError(f"--nats-nkey {nkey}: not a user nkey seed (it starts with SU)")
        return NatsCredentials(nkey_seed=seed)
    return NatsCredentials()


def nats_credentials_of(url: RoomUrl, flags) -> NatsCredentials:
    """:func:`nats_credentials` for the ``nats_*`` attributes of a parsed command line
    (a command that lacks some of the flags has them unset)."""
    return nats_credentials(
        url,
        user=getattr(flags, "nats_user", None),
        password_file=getattr(flags, "nats_password_file", None),
        token_file=getattr(flags, "nats_token_file", None),
        creds=getattr(flags, "nats_creds", None),
        nkey=getattr(flags, "nats_nkey", None),
    )
