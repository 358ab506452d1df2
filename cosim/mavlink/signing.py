"""MAVLink 2 message signing configuration (a 32-byte secret key, shared with the ground station).

A passphrase becomes the key ``sha256(passphrase)``, as MAVProxy's ``signing setup <pass>`` and
``signing key <pass>`` do, so a MAVProxy session keyed with the same passphrase interoperates.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from cosim.errors import CosimError

# 2015-01-01T00:00:00Z: the MAVLink 2 signing epoch (timestamps count 10 us from it)
_SIGNING_EPOCH_S = 1420070400.0


def signing_timestamp_now() -> int:
    """The current MAVLink 2 signing timestamp (units of 10 us since 2015-01-01)."""
    return int((time.time() - _SIGNING_EPOCH_S) * 100_000)


@dataclass(frozen=True)
class Signing:
    """Signing on the UDP links: outgoing frames are signed, inbound frames must carry a valid signature.

    Only the message types in ``allow_unsigned`` (HEARTBEAT, RADIO_STATUS by default, as the MAVLink
    signing guide suggests) are accepted unsigned; everything else unsigned, wrongly signed or replayed
    (timestamp not newer than the last one of its stream, or a new stream more than a minute old) is
    dropped and counted. The in-process policy link is inside the process and is not signed.
    """

    key: bytes = field(repr=False)
    link_id: int = 0
    allow_unsigned: frozenset[str] = frozenset({"HEARTBEAT", "RADIO_STATUS"})

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes | bytearray) or len(self.key) != 32:
            raise CosimError("signing key must be 32 bytes", field="mavlink.signing")
        if not 0 <= int(self.link_id) <= 255:
            raise CosimError(f"signing link id must be 0..255, got {self.link_id}", field="mavlink.signing.link_id")
        unknown = [n for n in self.allow_unsigned if f"MAVLINK_MSG_ID_{n}" not in vars(mavlink2)]
        if unknown:
            raise CosimError(f"unknown message names {unknown}", field="mavlink.signing.allow_unsigned")

    @classmethod
    def from_passphrase(cls, passphrase: str, **kw: object) -> Signing:
        """Key = sha256(passphrase), MAVProxy-compatible."""
        if not passphrase:
            raise CosimError("empty signing passphrase", field="mavlink.signing.passphrase")
        return cls(hashlib.sha256(passphrase.encode("utf-8")).digest(), **kw)  # type: ignore[arg-type]

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], **kw: object) -> Signing:
        """Key file: exactly 32 raw bytes, or 64 hexadecimal digits (surrounding whitespace ignored)."""
        p = Path(path)
        try:
            raw = p.read_bytes()
        except OSError as exc:
            raise CosimError(f"cannot read signing key file: {exc.strerror or exc}", file=p,
                             field="mavlink.signing.key_file") from None
        if len(raw) == 32:
            return cls(bytes(raw), **kw)  # type: ignore[arg-type]
        text = raw.strip()
        try:
            if len(text) == 64:
                return cls(bytes.fromhex(text.decode("ascii")), **kw)  # type: ignore[arg-type]
        except (ValueError, UnicodeDecodeError):
            pass
        raise CosimError(f"expected 32 raw bytes or 64 hex digits, got {len(raw)} bytes", file=p,
                         field="mavlink.signing.key_file")

    @property
    def allowed_ids(self) -> frozenset[int]:
        return frozenset(getattr(mavlink2, f"MAVLINK_MSG_ID_{n}") for n in self.allow_unsigned)

    def setup_encoder(self, mav: mavlink2.MAVLink) -> None:
        """Make ``mav`` sign what it packs."""
        mav.signing.secret_key = bytes(self.key)
        mav.signing.link_id = int(self.link_id)
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = signing_timestamp_now()
