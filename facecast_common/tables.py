"""Checking the tables of a parsed TOML settings file: unknown keys and wrong types.

The tracker's config and the client's mapping files are TOML read with :mod:`tomllib`;
what comes back is dicts of plain values. A typo must not be silently ignored and a
wrong type must not reach the code, so every table is checked against the keys it may
hold, and each error names the file and the dotted key (``map.toml: unknown key
shapes.jawOpen.gain; expected one of full, deadzone, enabled, name``).

A *schema* maps each key to its kind: ``bool``, ``str``, ``int`` (not a bool), ``float``
(any finite number, returned as float), ``list``, ``dict`` or ``object`` (any value, for a
key whose owner checks it itself). Range and meaning checks
stay with the module that knows the setting.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from facecast_common.errors import ConfigError

Schema = Mapping[str, type]

_KIND_NAMES = {
    bool: "a bool (true or false)",
    str: "a str (text in quotes)",
    int: "an integer",
    float: "a number",
    list: "a list",
    dict: "a table",
}


def shown(key: object) -> str:
    """A user's key as it appears in a one-line error: as typed, or quoted if it holds odd characters."""
    k = str(key)
    return k if k and k.isprintable() and not any(c.isspace() for c in k) and len(k) <= 64 else repr(k[:64])


def _short(value: object) -> str:
    r = repr(value)
    return r if len(r) <= 60 else r[:57] + "..."


def _at(source: str | None, dotted: str) -> str:
    return f"{source}: {dotted}" if source else dotted


def check_value(value: object, kind: type, where: str) -> Any:
    """``value`` if it is of ``kind`` (a float kind accepts any finite number and returns a
    float); else :class:`ConfigError` ``"WHERE must be KIND, got VALUE"``."""
    if kind is float:
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or (isinstance(value, int) and abs(value) > 1e300)
            or not math.isfinite(value)
        ):
            raise ConfigError(f"{where} must be a number, got {_short(value)}")
        return float(value)
    if kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, kind)
    if not ok:
        raise ConfigError(f"{where} must be {_KIND_NAMES.get(kind, kind.__name__)}, got {_short(value)}")
    return value


def require_table(value: object, source: str | None, dotted: str, hint: str = "") -> dict[str, Any]:
    """``value`` if it is a table (a dict), else :class:`ConfigError` ``"SOURCE: 'DOTTED' must
    be a table[ HINT]"``."""
    if not isinstance(value, dict):
        raise ConfigError(f"{_at(source, repr(dotted))} must be a table{' ' + hint if hint else ''}")
    return value


def check_keys(
    table: Mapping[str, object],
    known: Iterable[str],
    source: str | None,
    dotted: str = "",
    expected: str = "",
) -> None:
    """:class:`ConfigError` for the first key of ``table`` not in ``known``:
    ``"SOURCE: unknown key DOTTED.KEY; expected one of K1, K2"`` (or ``expected`` instead
    of the list, when a table holds named sub-tables)."""
    names = list(known)
    for k in table:
        if k not in names:
            key = f"{dotted}.{shown(k)}" if dotted else shown(k)
            raise ConfigError(
                f"{_at(source, 'unknown key ' + key)}; {expected or 'expected one of ' + ', '.join(names)}"
            )


def check_table(table: object, schema: Schema, source: str | None, dotted: str) -> dict[str, Any]:
    """The values of a table that holds only keys of ``schema``, each of its kind.

    Parameters
    ----------
    table : object
        What the TOML parser gave for the table (anything: it is checked to be a dict).
    schema : mapping of str to type
        The keys the table may hold and their kinds (see the module docstring).
    source : str or None
        The file name the messages start with (None: no file, e.g. values given in code).
    dotted : str
        The table's dotted name in the file (``"shapes.jawOpen"``).

    Returns
    -------
    dict
        The keys present, with float kinds converted to float. Missing keys are left out.

    Raises
    ------
    ConfigError
        Not a table, an unknown key or a value of the wrong kind; the message names the
        file and the dotted key.
    """
    t = require_table(table, source, dotted, "with keys " + ", ".join(schema))
    check_keys(t, schema, source, dotted)
    return {k: check_value(v, schema[k], _at(source, f"{dotted}.{k}")) for k, v in t.items()}
