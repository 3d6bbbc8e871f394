"""The signing key file: one fleet key, per-vehicle overrides, kept private on disk.

The ground station generates the keys (``os.urandom``) and keeps them in one JSON file that
only its owner may read (mode 0600; a file group or others can read is refused, as ssh refuses
a private key). The simulator reads the same file (``vehicle-sim --signing-key FILE``) to start
already provisioned. A key is never printed: listings and errors name it by
:func:`~.signing.key_fingerprint`.

Format (``version`` 1)::

    {"format": "gcs-swarm-signing-keys", "version": 1,
     "fleet": {"key": "<64 hex digits>", "created_utc": "2026-12-21T20:30:00Z"},
     "vehicles": {"3": {"key": "<64 hex digits>", "created_utc": "..."},
                  "7": null}}

``fleet`` signs every vehicle without an entry; a vehicle's entry overrides it, and ``null``
means that vehicle has no key (revoked: it flies unsigned, which ``--signing require`` refuses).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import KeyFileError
from .signing import KEY_LEN, key_fingerprint

__all__ = ["FORMAT", "KeyEntry", "KeyRing", "default_key_path", "generate_key", "load_keys", "save_keys"]

FORMAT = "gcs-swarm-signing-keys"
_HEX = frozenset("0123456789abcdefABCDEF")


def default_key_path() -> Path:
    """Where the key file is unless ``--keys`` says: ``$GCS_SWARM_KEYS``, else
    ``$XDG_CONFIG_HOME/gcs-swarm/signing-keys.json`` (``~/.config/...``)."""
    env = os.environ.get("GCS_SWARM_KEYS")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "gcs-swarm" / "signing-keys.json"


def generate_key() -> bytes:
    """A new 32-byte secret key from the operating system's random source."""
    return os.urandom(KEY_LEN)


def _now_utc() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass(frozen=True)
class KeyEntry:
    """One key and when it was made (``repr`` never shows the key)."""

    key: bytes = field(repr=False)
    created_utc: str = ""

    @property
    def fingerprint(self) -> str:
        return key_fingerprint(self.key)

    @classmethod
    def new(cls) -> KeyEntry:
        return cls(generate_key(), _now_utc())


@dataclass(frozen=True)
class KeyRing:
    """The keys by system id: ``vehicles[sysid]`` (None: explicitly none), else ``fleet``.

    Attributes
    ----------
    fleet : KeyEntry or None
    vehicles : mapping of int -> KeyEntry or None
    path : Path or None
        Where it was read from.
    """

    fleet: KeyEntry | None = None
    vehicles: Mapping[int, KeyEntry | None] = field(default_factory=dict)
    path: Path | None = None

    def entry_for(self, sysid: int) -> KeyEntry | None:
        if sysid in self.vehicles:
            return self.vehicles[sysid]
        return self.fleet

    def key_for(self, sysid: int) -> bytes | None:
        """The key frames of ``sysid`` are signed with, or None."""
        e = self.entry_for(sysid)
        return None if e is None else e.key

    @property
    def empty(self) -> bool:
        return self.fleet is None and not any(self.vehicles.values())

    def with_vehicle(self, sysid: int, entry: KeyEntry | None) -> KeyRing:
        return KeyRing(self.fleet, {**self.vehicles, sysid: entry}, self.path)

    def with_fleet(self, entry: KeyEntry | None) -> KeyRing:
        return KeyRing(entry, dict(self.vehicles), self.path)

    def describe(self) -> list[str]:
        """One line per key, by fingerprint (what ``gcs-swarm keys list`` prints)."""
        lines = [f"fleet: {self.fleet.fingerprint} (created {self.fleet.created_utc})" if self.fleet
                 else "fleet: none"]
        for sysid in sorted(self.vehicles):
            e = self.vehicles[sysid]
            lines.append(f"sysid {sysid}: " + (f"{e.fingerprint} (created {e.created_utc})" if e
                                                else "none (revoked: unsigned)"))
        return lines


def _entry(path: Path, where: str, raw: Any) -> KeyEntry | None:
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise KeyFileError(path, f"expected an object with 'key', got {type(raw).__name__}", field=where)
    unknown = set(raw) - {"key", "created_utc"}
    if unknown:
        raise KeyFileError(path, f"unknown field(s) {sorted(unknown)}", field=where)
    hexkey = raw.get("key")
    if not isinstance(hexkey, str) or len(hexkey) != 2 * KEY_LEN or not set(hexkey) <= _HEX:
        # never echo the value: it may be a key
        raise KeyFileError(path, f"must be {2 * KEY_LEN} hexadecimal digits (a {KEY_LEN}-byte key)",
                           field=f"{where}.key")
    created = raw.get("created_utc", "")
    if not isinstance(created, str):
        raise KeyFileError(path, "must be a string", field=f"{where}.created_utc")
    key = bytes.fromhex(hexkey)
    if key == bytes(KEY_LEN):
        raise KeyFileError(path, "an all-zero key disables signing; use null for 'no key'", field=f"{where}.key")
    return KeyEntry(key, created)


def check_private(path: Path) -> None:
    """Refuse a key file that is not a regular file or that group or others may read."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise KeyFileError(path, "no such key file (create one: gcs-swarm keys generate --keys FILE)") from None
    except OSError as exc:
        raise KeyFileError(path, f"cannot read: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(path, "not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise KeyFileError(path, f"mode {mode:04o} lets group or others read or write the keys; "
                                 f"run: chmod 600 {path}")
    if hasattr(os, "geteuid") and st.st_uid != os.geteuid():
        raise KeyFileError(path, f"owned by uid {st.st_uid}, not by this user ({os.geteuid()})")


def load_keys(path: str | os.PathLike[str]) -> KeyRing:
    """Read a key file (see the module's docstring for the format).

    Raises
    ------
    KeyFileError
        Naming the file and the field: missing, readable by group or others, not JSON, a
        malformed entry (the key itself is never in the message).
    """
    p = Path(path)
    check_private(p)
    try:
        raw = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(p, f"cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise KeyFileError(p, f"not JSON (line {exc.lineno}, column {exc.colno})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise KeyFileError(p, f"not a gcs-swarm key file (expected \"format\": \"{FORMAT}\")", field="format")
    if raw.get("version") != 1:
        raise KeyFileError(p, f"unsupported version {raw.get('version')!r} (this gcs-swarm reads 1)",
                           field="version")
    unknown = set(raw) - {"format", "version", "fleet", "vehicles"}
    if unknown:
        raise KeyFileError(p, f"unknown field(s) {sorted(unknown)}")
    fleet = _entry(p, "fleet", raw.get("fleet"))
    vehicles_raw = raw.get("vehicles", {})
    if not isinstance(vehicles_raw, dict):
        raise KeyFileError(p, "must be an object of system id -> key", field="vehicles")
    vehicles: dict[int, KeyEntry | None] = {}
    for k, v in vehicles_raw.items():
        if not (k.isdigit() and 1 <= int(k) <= 255):
            raise KeyFileError(p, f"system id must be 1..255, got {k!r}", field="vehicles")
        vehicles[int(k)] = _entry(p, f"vehicles.{k}", v)
    return KeyRing(fleet, vehicles, p)


def save_keys(ring: KeyRing, path: str | os.PathLike[str]) -> Path:
    """Write ``ring`` to ``path`` with mode 0600 (a new file renamed over the old one: never a
    moment with the keys readable, never half a file). Returns the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True, mode=0o700)

    def enc(e: KeyEntry | None) -> dict[str, str] | None:
        return None if e is None else {"key": e.key.hex(), "created_utc": e.created_utc}

    doc = {"format": FORMAT, "version": 1, "fleet": enc(ring.fleet),
           "vehicles": {str(k): enc(v) for k, v in sorted(ring.vehicles.items())}}
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
            f.write("\n")
        os.chmod(tmp, 0o600)  # whatever the umask did
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return p
