"""[mission.signing]: MAVLink 2 message signing of every vehicle link (`protocols.mavlink.signing`).

    [mission.signing]
    key_file = "swarm.key"     # 32 raw bytes or 64 hex digits, mode 0600 or stricter
    # or: passphrase = "..."   # the key is its SHA-256, as MAVProxy's `signing setup` makes it
    require = true             # false: unsigned or wrongly signed frames are accepted, flagged
    timestamp_file = "..."     # default: KEY_FILE.timestamp (with a passphrase:
                               # signing.timestamp beside the mission file)

Relative file names are relative to the mission file's folder. `groundstation signing keygen`
writes a key file; `groundstation signing setup` installs it on the vehicles.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from protocols.mavlink.signing import (
    SigningKeyError,
    key_from_passphrase,
    read_key,
    timestamp_path,
)
from protocols.tables import ConfigError, Table


@dataclass(frozen=True)
class SigningConfig:
    """Where the key comes from; :meth:`load_key` reads it when a run starts, so a run folder's
    copy of the mission (without the key file beside it) still loads for `plot` and `view`."""

    key_file: Path | None
    passphrase: str | None
    require: bool
    #: Where our signing timestamp is kept between runs.
    timestamp_file: Path
    #: The field the key comes from, for errors.
    field: str

    def __repr__(self) -> str:  # never print a passphrase
        return f"SigningConfig({self.field}, require={self.require})"

    def load_key(self) -> bytes:
        """The key; ConfigError naming the field and why it cannot be used."""
        try:
            if self.key_file is not None:
                return read_key(self.key_file)
            assert self.passphrase is not None
            return key_from_passphrase(self.passphrase)
        except SigningKeyError as err:
            raise ConfigError(self.field, str(err)) from None


def _path(table: Table, key: str, base_dir: Path) -> Path:
    value = table.raw(key)
    if not isinstance(value, str) or not value:
        raise ConfigError(table.field(key), "must be a file name")
    path = Path(value).expanduser()
    return path if path.is_absolute() else base_dir / path


def parse_signing(table: Table, base_dir: Path) -> SigningConfig:
    """Read [mission.signing] (the key itself is read by `SigningConfig.load_key`)."""
    if table.has("key_file") == table.has("passphrase"):
        raise ConfigError(table.field("key_file"), "give either key_file or passphrase")
    key_file, passphrase = None, None
    if table.has("key_file"):
        key_file = _path(table, "key_file", base_dir)
        default_stamp = timestamp_path(key_file)
    else:
        passphrase = table.raw("passphrase")
        if not isinstance(passphrase, str) or not passphrase:
            raise ConfigError(table.field("passphrase"), "must be a non-empty string")
        default_stamp = base_dir / "signing.timestamp"
    stamp = _path(table, "timestamp_file", base_dir) if table.has("timestamp_file") else None
    require = table.boolean("require", True)
    table.finish()
    field = table.field("key_file" if key_file is not None else "passphrase")
    return SigningConfig(key_file, passphrase, require, stamp or default_stamp, field)
