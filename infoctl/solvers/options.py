"""The one way a solver's options are read: a ``**options`` dict into its settings dataclass."""

from __future__ import annotations

import dataclasses

__all__ = ["options_from"]


def options_from(cls, given: dict, solver: str, aliases: dict[str, str] | None = None):
    """``cls(**given)`` for the settings dataclass ``cls`` of ``solver``, with ``aliases`` (other
    names of fields) resolved; TypeError naming an unknown key and the valid ones."""
    fields = {f.name for f in dataclasses.fields(cls)}
    kw = {}
    for key, value in given.items():
        name = (aliases or {}).get(key, key)
        if name not in fields:
            raise TypeError(f"{solver}: unknown option {key!r} (valid: {', '.join(sorted(fields))})")
        kw[name] = value
    return cls(**kw)
