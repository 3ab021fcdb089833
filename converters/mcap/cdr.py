"""Fast CDR for fixed-layout messages, with the byte layout made by mcap-ros2-support.

Within one exported episode every message of a channel has the same layout (same joint names,
same array lengths); only numbers change. :class:`CdrTemplate` therefore encodes one message
with the real ROS 2 encoder of ``mcap-ros2-support``, filled with unique sentinel numbers,
finds where each sentinel landed, and then writes whole episodes by patching numbers into
copies of that template with numpy. Decoding does the reverse after checking that every
non-number byte equals the template. When a layout cannot be templated (a sentinel is not
found exactly once) or a message does not match, the generic encoder/decoder is used instead,
so the result is always exactly what ``mcap-ros2-support`` produces and reads.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from locodata.errors import require

#: Builds a message dict from numeric slots and a (sec, nanosec) stamp.
MessageBuilder = Callable[[Sequence[float], tuple[int, int]], dict[str, Any]]
#: Reads the numeric slots back out of a decoded message object.
SlotReader = Callable[[Any], Sequence[float]]

_SENTINEL_F64 = 0x7E1D_5EA7_0000_0000
_SENTINEL_I64 = 0x3C5A_71E1_0000_0000
_SENTINEL_SEC = 0x5A5E_C0DE
_SENTINEL_NSEC = 0x3B9A_C9F7  # 999_999_991 < 1e9


def _encoder(type_name: str, msgdef: str):
    dynamic = require("mcap_ros2._dynamic", "mcap")
    return dynamic.serialize_dynamic(type_name, msgdef)[type_name]


def _decoder(type_name: str, msgdef: str):
    dynamic = require("mcap_ros2._dynamic", "mcap")
    return dynamic.generate_dynamic(type_name, msgdef)[type_name]


def _find_once(haystack: bytes, needle: bytes) -> int | None:
    first = haystack.find(needle)
    if first < 0 or haystack.find(needle, first + 1) >= 0:
        return None
    return first


class CdrTemplate:
    """Encode/decode messages of one type whose only varying parts are numeric slots.

    Args:
        type_name: ROS 2 type, e.g. ``sensor_msgs/msg/JointState``.
        msgdef: its concatenated ``ros2msg`` definition.
        n_slots: how many numbers vary per message.
        build: makes the message dict from ``n_slots`` numbers and a stamp.
        read: reads the ``n_slots`` numbers from a decoded message (generic path).
        slot_dtype: ``float64`` or ``int64`` (the CDR type of every slot).
        stamped: whether the message carries a ``builtin_interfaces/Time`` stamp.
    """

    def __init__(
        self,
        type_name: str,
        msgdef: str,
        n_slots: int,
        build: MessageBuilder,
        read: SlotReader,
        *,
        slot_dtype: str = "float64",
        stamped: bool = True,
    ) -> None:
        self.type_name = type_name
        self.msgdef = msgdef
        self.n_slots = n_slots
        self.build = build
        self.read = read
        self.slot_dtype = np.dtype("<f8" if slot_dtype == "float64" else "<i8")
        self.stamped = stamped
        self._encode = _encoder(type_name, msgdef)
        self._decode: Callable[[bytes], Any] | None = None
        self.template: np.ndarray | None = None
        self.slot_offsets = np.zeros(0, np.int64)
        self.stamp_offsets: tuple[int, int] | None = None
        self._make_template()

    # ------------------------------------------------------------------------ template
    def _sentinels(self) -> np.ndarray:
        base = _SENTINEL_F64 if self.slot_dtype.kind == "f" else _SENTINEL_I64
        bits = np.arange(self.n_slots, dtype=np.uint64) + np.uint64(base)
        return bits.view(self.slot_dtype)

    def _make_template(self) -> None:
        sentinels = self._sentinels()
        stamp = (_SENTINEL_SEC, _SENTINEL_NSEC) if self.stamped else (0, 0)
        data = self._encode(self.build(sentinels.tolist(), stamp))
        offsets = []
        for value in sentinels:
            off = _find_once(data, value.tobytes())
            if off is None:
                return
            offsets.append(off)
        if self.stamped:
            sec = _find_once(data, np.int32(_SENTINEL_SEC).tobytes())
            nsec = _find_once(data, np.uint32(_SENTINEL_NSEC).tobytes())
            if sec is None or nsec is None:
                return
            self.stamp_offsets = (sec, nsec)
        self.slot_offsets = np.asarray(offsets, np.int64)
        template = np.frombuffer(data, np.uint8).copy()
        self.template = template
        mask = np.ones(len(template), bool)
        for off in self.slot_offsets:
            mask[off : off + 8] = False
        if self.stamp_offsets:
            for off in self.stamp_offsets:
                mask[off : off + 4] = False
        self._constant = mask

    @property
    def fast(self) -> bool:
        """True when messages are patched into a template (the layout was found)."""
        return self.template is not None

    # ------------------------------------------------------------------------- encode
    def encode_all(self, slots: np.ndarray, sec: np.ndarray, nsec: np.ndarray) -> list[bytes]:
        """Encode ``len(slots)`` messages (``slots`` is ``[N, n_slots]``)."""
        slots = np.ascontiguousarray(slots, self.slot_dtype).reshape(len(slots), self.n_slots)
        if not self.fast:
            return [
                self._encode(self.build(row.tolist(), (int(s), int(ns))))
                for row, s, ns in zip(slots, sec, nsec, strict=True)
            ]
        n = len(slots)
        buf = np.tile(self.template, (n, 1))
        cols = (self.slot_offsets[:, None] + np.arange(8)[None, :]).reshape(-1)
        buf[:, cols] = slots.view(np.uint8).reshape(n, -1)
        if self.stamp_offsets:
            s_off, ns_off = self.stamp_offsets
            buf[:, s_off : s_off + 4] = np.asarray(sec, "<i4").view(np.uint8).reshape(n, 4)
            buf[:, ns_off : ns_off + 4] = np.asarray(nsec, "<u4").view(np.uint8).reshape(n, 4)
        width = buf.shape[1]
        flat = buf.tobytes()
        return [flat[i * width : (i + 1) * width] for i in range(n)]

    # ------------------------------------------------------------------------- decode
    def decode_all(self, payloads: Sequence[bytes]) -> np.ndarray:
        """Decode messages back to ``[N, n_slots]`` (fast when they match the template)."""
        n = len(payloads)
        if self.fast and n and all(len(p) == len(self.template) for p in payloads):
            buf = np.frombuffer(b"".join(payloads), np.uint8).reshape(n, -1)
            if np.array_equal(buf[:, self._constant],
                              np.broadcast_to(self.template[self._constant],
                                              (n, int(self._constant.sum())))):
                cols = (self.slot_offsets[:, None] + np.arange(8)[None, :]).reshape(-1)
                return buf[:, cols].copy().view(self.slot_dtype).reshape(n, self.n_slots)
        if self._decode is None:
            self._decode = _decoder(self.type_name, self.msgdef)
        out = np.empty((n, self.n_slots), self.slot_dtype)
        for i, data in enumerate(payloads):
            values = list(self.read(self._decode(data)))
            if len(values) != self.n_slots:
                raise ValueError(
                    f"message {i} holds {len(values)} numbers, expected {self.n_slots}"
                )
            out[i] = values
        return out
