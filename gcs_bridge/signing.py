"""MAVLink 2 message signing (https://mavlink.io/en/guide/message_signing.html), optional.

With a key, every link signs what it sends, and drops (and counts) every message that arrives
unsigned or badly signed (wrong key, replayed or old timestamp): pymavlink's parser does the
check, this module sets it up (and has the signature compared before pymavlink records a
stream's timestamp, so a forged packet cannot block a genuine sender). SETUP_SIGNING (a new key,
or all zeros to turn signing off) is taken only on a link marked trusted, as the spec requires;
the key is then stored atomically in the key file (first: a key that cannot be stored is not
taken) so a restart keeps it.

Key file: 64 hex digits (the 32-byte key), or any other text, taken as a passphrase whose SHA-256
is the key (MAVProxy's `signing setup <passphrase>` and QGroundControl make the same key).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from pathlib import Path

EPOCH_2015 = 1420070400  # signing timestamps count 10 us units from 2015-01-01 UTC


class SigningError(ValueError):
    pass


def timestamp_now(unix_s: float | None = None) -> int:
    """The signing timestamp of now: 10 us units since 2015-01-01."""
    return int((max(time.time() if unix_s is None else unix_s, EPOCH_2015) - EPOCH_2015) * 100_000)


def key_from_text(text: str) -> bytes:
    t = text.strip()
    if len(t) == 64:
        try:
            return bytes.fromhex(t)
        except ValueError:
            pass
    if not t:
        raise SigningError("empty signing key")
    return hashlib.sha256(t.encode()).digest()


def load_key(path: str | os.PathLike) -> bytes | None:
    """The key in the file; None if the file does not exist (signing off)."""
    p = Path(path)
    if not p.exists():
        return None
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningError(f"signing key file {p}: unreadable ({exc})") from exc
    try:
        key = key_from_text(text)
    except SigningError as exc:
        raise SigningError(f"signing key file {p}: {exc}") from exc
    return None if not any(key) else key  # all zeros means off, as in SETUP_SIGNING


def save_key(path: str | os.PathLike, key: bytes | None) -> None:
    """Write the key (hex) atomically, owner-only; None removes the file."""
    p = Path(path)
    if key is None:
        p.unlink(missing_ok=True)
        return
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".key-", dir=p.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(key.hex() + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o600)
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def configure(sender, parser, key: bytes | None, link_id: int) -> None:
    """Set up one link's pymavlink MAVLink objects: ``sender`` signs, ``parser`` checks.

    The parser rejects every unsigned message (its callback says no, so pymavlink counts it in
    ``reject_count``) and every bad signature (``badsig_count`` too)."""
    if key is not None and len(key) != 32:
        raise SigningError(f"signing key of {len(key)} bytes, expected 32")
    for mav in (sender, parser):
        mav.signing.secret_key = key
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp_now()
        mav.signing.stream_timestamps = {}
    sender.signing.sign_outgoing = key is not None
    parser.signing.sign_outgoing = False
    parser.signing.allow_unsigned_callback = (lambda _mav, _msg_id: False) if key is not None else None
    _check_signature_first(parser)


def _check_signature_first(parser) -> None:
    """pymavlink (2.4.x) records a stream's timestamp *before* it compares the signature, so one
    forged packet (any key) with a far-future timestamp and a client's link id, system and
    component would make every later genuine message of that client "old": a denial of service
    without the key. Check the signature first (as the C library does), then pymavlink's own
    check (timestamps, replay) for the packets that carry a good one."""
    if "check_signature" in vars(parser):
        return
    pymavlink_check = parser.check_signature

    def check_signature(msgbuf, src_system, src_component) -> bool:
        h = hashlib.sha256()
        h.update(parser.signing.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        return pymavlink_check(msgbuf, src_system, src_component)

    parser.check_signature = check_signature


def refresh_timestamp(sender) -> None:
    """Keep the outgoing timestamp on the clock (pymavlink only adds 1 per message), so a receiver
    that starts later does not see our stream as older than a minute."""
    now = timestamp_now()
    if sender.signing.timestamp < now:
        sender.signing.timestamp = now


def rejected(parser) -> int:
    """Messages this parser dropped for signing: unsigned, or badly signed."""
    return int(parser.signing.reject_count)
