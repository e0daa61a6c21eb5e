"""The encoded form of one frame, as it travels inside a ``Frame`` message.

It lives apart from ``rwarp.common.frame_codec`` so that ``rwarp.common.protocol`` can carry
it without importing the codec, which in turn raises ``rwarp.common.protocol.ProtocolError``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

CODECS = ("lossless", "lossy")


class BlobFormat(IntEnum):
    """First byte of every blob: how the rest is laid out (see docs/protocol.md)."""

    WORDS = 1
    FLOAT32 = 2
    LOG = 3
    OCTAHEDRAL = 4
    COLOR = 5
    JPEG = 6
    TABLE = 7
    VIDEO = 8
    GLASS_TABLE = 9
    VIDEO_LOG = 10
    VIDEO_OCTAHEDRAL = 11
    VIDEO_LABELS = 12


@dataclass(frozen=True)
class EncodedLayers:
    """One frame's planes as compressed blobs, one per transmitted plane.

    ``width`` x ``height`` is the reference resolution (guard band included). ``layers`` maps
    a blob name to its bytes; which blobs a frame carries and what each holds is documented in
    ``docs/protocol.md`` (every blob starts with its own small header, so it decodes alone).
    """

    width: int
    height: int
    codec: str
    layers: dict[str, bytes]

    def nbytes(self) -> dict[str, int]:
        """Bytes per transmitted blob."""
        return {name: len(blob) for name, blob in self.layers.items()}

    @property
    def total_bytes(self) -> int:
        """Bytes of all blobs together (the msgpack framing adds a few dozen more)."""
        return sum(len(blob) for blob in self.layers.values())
