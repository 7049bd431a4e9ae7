"""Attachment of every put (little-endian): the sender's wall clock in ns at the put (int64); for a
packet the relay forwards, the origin site's stamp of it (int64); then the publisher's counter:
``b"TLc1"``, the publisher's id (uint64, random per :class:`Publisher`: a restarted process or a
second publisher on one key is another one) and the number of puts before this one (uint64). 28
bytes, or 36 with the origin stamp; 8 and 16 (no counter, older senders) are read as before. The
recorder uses the first stamp as MCAP ``publish_time``, latency is measured from the stamps, and a
gap between two consecutive counters of one publisher is messages it put that did not arrive.
"""

from __future__ import annotations

import struct

import zenoh

__all__ = ["ATTACHMENT", "ATTACHMENT_RELAYED", "COUNTER_MAGIC", "origin_time_ns", "put_counter", "send_time_ns"]


_STAMP = struct.Struct("<q")


_STAMP2 = struct.Struct("<qq")


COUNTER_MAGIC = b"TLc1"


_COUNTER = struct.Struct("<4sQQ")  # magic, publisher id, puts before this one


_ATT1 = struct.Struct("<q4sQQ")  # send stamp + counter


_ATT2 = struct.Struct("<qq4sQQ")  # send stamp, origin stamp + counter


# The two formats of a put's attachment, for a reader that unpacks stamp and counter in one step
# (the recorder's hot path): (send ns, magic, publisher id, counter), with the origin's ns second
# in a relayed packet's.
ATTACHMENT = _ATT1


ATTACHMENT_RELAYED = _ATT2


_STAMP_SIZES = (_STAMP.size, _STAMP2.size, _ATT1.size, _ATT2.size)


def _att_bytes(attachment: zenoh.ZBytes | bytes | None) -> bytes:
    if attachment is None:
        return b""
    return attachment if isinstance(attachment, bytes) else attachment.to_bytes()


def send_time_ns(attachment: zenoh.ZBytes | bytes | None) -> int | None:
    """The sender's wall-clock ns from a put's attachment, or None if it has none (or a bad one)."""
    b = _att_bytes(attachment)
    if len(b) not in _STAMP_SIZES:
        return None
    ns = int(_STAMP.unpack_from(b)[0])
    return ns if ns > 0 else None  # a stamp before 1970 is garbage (and no MCAP time)


def origin_time_ns(attachment: zenoh.ZBytes | bytes | None) -> int | None:
    """For a packet the relay forwarded: when its origin (the site) sent it (the attachment's second
    stamp), or None."""
    b = _att_bytes(attachment)
    ns = int(_STAMP2.unpack_from(b)[1]) if len(b) in (_STAMP2.size, _ATT2.size) else 0
    return ns if ns > 0 else None


def put_counter(attachment: zenoh.ZBytes | bytes | None) -> tuple[int, int] | None:
    """(publisher id, puts it made before this one) from a put's attachment, or None (an older
    sender, or an attachment that is not one of ours)."""
    b = _att_bytes(attachment)
    if len(b) not in (_ATT1.size, _ATT2.size):
        return None
    magic, pub_id, n = _COUNTER.unpack_from(b, len(b) - _COUNTER.size)
    return (int(pub_id), int(n)) if magic == COUNTER_MAGIC else None
