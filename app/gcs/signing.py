"""MAVLink 2 message signing for the camera component (and, if wanted, the vehicle link): the key is read from a
file, never from the station config; outgoing packets are signed, incoming signatures are checked by pymavlink.

Key file formats: exactly 32 raw bytes; or a text line of 64 hex digits; or a text passphrase, hashed with SHA-256
like MAVProxy's `signing setup PASSPHRASE` and QGroundControl's signing key, so the same passphrase works there.
"""
from __future__ import annotations

import hashlib
import logging
import re
import time
from pathlib import Path

from app.gcs.config import GcsError

log = logging.getLogger(__name__)

KEY_LEN_BYTES = 32
# MAVLink signing timestamps count 10 microsecond units since 2015-01-01 00:00:00 UTC.
_EPOCH_2015_S = 1420070400


def load_signing_key(path: Path) -> bytes:
    """Read a 32-byte secret key from `path` (raw, hex or passphrase). Raises GcsError naming the file only."""
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise GcsError(f"cannot read the MAVLink signing key file {path}: {exc.strerror or exc}") from exc
    if len(raw) == KEY_LEN_BYTES:
        return raw
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError as exc:
        raise GcsError(f"MAVLink signing key file {path}: neither 32 raw bytes nor a text line") from exc
    if not text:
        raise GcsError(f"MAVLink signing key file {path} is empty")
    if re.fullmatch(r"[0-9a-fA-F]{64}", text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode("utf-8")).digest()


def signing_timestamp_now(now_unix_s: float | None = None) -> int:
    """The current MAVLink signing timestamp (10 us units since 2015-01-01), monotone with wall time."""
    now = time.time() if now_unix_s is None else now_unix_s
    return max(0, int((now - _EPOCH_2015_S) * 100_000))


def apply_signing(mav: object, key: bytes, link_id: int = 0) -> None:
    """Enable signing on a pymavlink `MAVLink` object (or a mavutil connection's `.mav`).

    Outgoing packets are signed. Unsigned or badly signed incoming packets are still decoded (so that the
    receiver can log and refuse them with `msg.get_signed()`), never trusted: callers must check.
    """
    if len(key) != KEY_LEN_BYTES:
        raise GcsError(f"a MAVLink signing key has {KEY_LEN_BYTES} bytes, got {len(key)}")
    signing = mav.signing  # type: ignore[attr-defined]
    signing.secret_key = bytes(key)
    signing.link_id = int(link_id)
    signing.timestamp = signing_timestamp_now()
    signing.sign_outgoing = True
    signing.allow_unsigned_callback = _decode_unsigned


def _decode_unsigned(_mav: object, _msg_id: int) -> bool:
    # Decoded, but get_signed() stays False: the component refuses commands from such packets itself.
    return True
