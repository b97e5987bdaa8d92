"""The episode store: a directory with one JSON record per finished episode.

Layout::

    DIR/store.json            the header: format, scenario content hash, provenance, objects
    DIR/episodes/<key>.json   one episode (infoctl.evaluation.episodes.Job.key)

Every file is written to a temporary file in its directory, flushed to disk (``fsync``) and
renamed over its name, and the directory is synced after the rename: a kill at any moment
leaves either the whole record or none (and perhaps a ``.*.tmp`` file, which readers skip and
the next writer of the store removes). Records are only added, never rewritten, so a resumed
run and the run it resumes never write the same file.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from ..results import to_jsonable, umask

__all__ = ["FORMAT", "StoreError", "EpisodeStore"]

FORMAT = "infoctl-episode-store"
VERSION = 1
HEADER = "store.json"
EPISODES = "episodes"


class StoreError(ValueError):
    """Not a store, or a store of another scenario content."""


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(text.encode())
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


class EpisodeStore:
    """An opened store; :meth:`open` reads one, :meth:`create` makes one."""

    def __init__(self, root: Path, header: dict) -> None:
        self.root = Path(root)
        self.header = header

    @property
    def scenario_hash(self) -> str:
        return self.header["scenario_hash"]

    @staticmethod
    def exists(root) -> bool:
        """Whether ``root`` holds anything (a store or not): an empty or missing one does not."""
        p = Path(root)
        return p.exists() and (not p.is_dir() or any(p.iterdir()))

    @classmethod
    def open(cls, root) -> EpisodeStore:
        """Read the header of the store at ``root``; StoreError when it is not a store."""
        p = Path(root)
        if not p.is_dir():
            raise StoreError(f"{p}: not a store (not a directory)")
        h = p / HEADER
        try:
            header = json.loads(h.read_text())
        except FileNotFoundError:
            raise StoreError(f"{p}: not a store (no {HEADER})") from None
        except (OSError, ValueError) as e:
            raise StoreError(f"{h}: not a store header ({e})") from None
        if not isinstance(header, dict) or header.get("format") != FORMAT:
            raise StoreError(f"{h}: format: not an {FORMAT} header")
        if header.get("version") != VERSION:
            raise StoreError(f"{h}: version: expected {VERSION}, got {header.get('version')!r}")
        for k in ("scenario_hash", "provenance", "objects", "horizon", "dt"):
            if k not in header:
                raise StoreError(f"{h}: {k}: missing")
        return cls(p, header)

    @classmethod
    def create(cls, root, header: dict) -> EpisodeStore:
        """Make a store at ``root`` (missing or an empty directory) with this header."""
        p = Path(root)
        (p / EPISODES).mkdir(parents=True, exist_ok=True)
        full = {"format": FORMAT, "version": VERSION} | header
        _write_atomic(p / HEADER, json.dumps(to_jsonable(full), indent=1, sort_keys=True))
        return cls(p, to_jsonable(full))

    def check_scenario(self, scenario_hash: str, scenario: str) -> None:
        if scenario_hash != self.scenario_hash:
            raise StoreError(
                f"{self.root}: scenario_hash: the store was made from another scenario content "
                f"({self.header['provenance'].get('scenario')}, hash {self.scenario_hash}) than "
                f"{scenario} with these options (hash {scenario_hash})"
            )

    def path(self, key: str) -> Path:
        return self.root / EPISODES / f"{key}.json"

    def keys(self) -> set[str]:
        d = self.root / EPISODES
        if not d.is_dir():
            return set()
        return {f.name[:-5] for f in d.iterdir() if f.name.endswith(".json") and not f.name.startswith(".")}

    def records(self) -> list[dict]:
        """Every record (in key order); StoreError naming a record that does not parse."""
        out = []
        for k in sorted(self.keys()):
            f = self.path(k)
            try:
                rec = json.loads(f.read_text())
            except (OSError, ValueError) as e:
                raise StoreError(f"{f}: not an episode record ({e})") from None
            if rec.get("key") != k or rec.get("scenario_hash") != self.scenario_hash:
                raise StoreError(f"{f}: key: the record is not this store's episode {k}")
            out.append(rec)
        return out

    def remove_temporaries(self) -> int:
        """Delete the ``.*.tmp`` files a killed writer left; how many."""
        n = 0
        for d in (self.root, self.root / EPISODES):
            for f in d.glob(".*.tmp") if d.is_dir() else []:
                f.unlink(missing_ok=True)
                n += 1
        return n

    def write(self, record: dict) -> None:
        """Add one episode record (atomically; never overwrites one)."""
        key = record["key"]
        if record.get("scenario_hash") != self.scenario_hash:
            raise StoreError(f"{self.root}: record {key} is of another scenario content")
        _write_atomic(self.path(key), json.dumps(to_jsonable(record), sort_keys=True))
