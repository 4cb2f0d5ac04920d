"""The rig's datagram protocol: the two messages, and the gate that sorts what arrives (stdlib only).

Little-endian, one message per UDP datagram, no padding:

* rig -> controller, a **sample**: ``uint32 sequence, float64 t (s), float64 acceleration (m/s^2)``
  repeated once per accelerometer, in the model's sensor order: 12 + 8 p bytes;
* controller -> rig, a **reply**: ``uint32 sequence, float64 force (N)``: 12 bytes, the sequence
  number of the sample it answers.

The rig applies the force of reply k from its sample k + 1 on (the pairing of the project's loop:
the sample of instant k is read under the force of instant k - 1). A reply that has not arrived
before the rig's next sample leaves the previous force held. A sample that never arrives, or that
arrives after a later one, is a dropped sample for the estimator.

:class:`Gate` decides, datagram by datagram, what the estimator sees. Its state is a fixed set of
numbers (the last sample's sequence and time, a counter per kind of bad traffic), so that no
traffic, however much or however malformed, grows it.

Run:  python -c "from accfb_mujoco.numerics.udp_protocol import *; print(pack_sample(0, 0.0, (9.81,)).hex())"
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

HEADER = struct.Struct("<Id")  # sequence, t (s)
REPLY = struct.Struct("<Id")  # sequence, force (N)
SEQUENCE_MODULO = 2**32  # sequence numbers wrap around (serial-number arithmetic, RFC 1982)
FLOOD_FRACTION = 0.5  # a sample less than this many control periods after the last is flooding
# The longest gap in the rig's times that is filled with dropped samples: 1 s, or 10 control
# periods where a period is longer (a gap of more is a time jump, refused)
MAX_GAP = 1.0  # s
MAX_GAP_PERIODS = 10

# Each kind of traffic the gate refuses (or accepts with a remark), counted under this name.
KINDS = (
    "wrong_size",  # a datagram that is not 12 + 8 p bytes
    "non_finite_t",  # t is NaN or infinite
    "repeated_sequence",  # the sequence number of the last accepted sample again
    "out_of_order",  # a sequence number before the last accepted one: too late, a dropped sample
    "decreasing_t",  # t not after the last accepted sample's
    "flood",  # t less than FLOOD_FRACTION control periods after the last accepted sample's
    "time_jump",  # t more than max(MAX_GAP, MAX_GAP_PERIODS periods) after the last accepted sample's
    "missing",  # samples skipped by the sequence numbers: dropped samples for the estimator
    "non_finite_acceleration",  # an accepted sample with a NaN or infinite reading: a dropped read
    "timeouts",  # silences of the rig longer than the timeout (counted once per silence)
)


def sample_format(p: int) -> struct.Struct:
    """The rig's sample for ``p`` accelerometers: ``<I d`` and ``p`` float64."""
    if p < 1:
        raise ValueError(f"a sample carries at least one acceleration, got p = {p}")
    return struct.Struct(f"<Id{p}d")


def pack_sample(sequence: int, t: float, accelerations) -> bytes:
    """A sample datagram: ``sequence`` (mod 2^32), ``t`` in s, one acceleration in m/s^2 per accelerometer."""
    a = tuple(float(v) for v in accelerations)
    return sample_format(len(a)).pack(sequence % SEQUENCE_MODULO, float(t), *a)


def pack_reply(sequence: int, force: float) -> bytes:
    """A reply datagram: the answered sample's ``sequence`` and the force in N to hold from the next sample."""
    return REPLY.pack(sequence % SEQUENCE_MODULO, float(force))


def unpack_reply(data: bytes) -> tuple[int, float] | None:
    """(sequence, force in N) of a reply, or None if ``data`` is not one (wrong size)."""
    if len(data) != REPLY.size:
        return None
    return REPLY.unpack(data)


def after(a: int, b: int) -> bool:
    """Whether sequence number ``a`` comes after ``b`` (serial-number arithmetic modulo 2^32)."""
    return 0 < (a - b) % SEQUENCE_MODULO < SEQUENCE_MODULO // 2


@dataclass(frozen=True)
class Sample:
    """An accepted sample: its sequence, t in s, the readings in m/s^2 (NaN: a dropped read);
    ``missing``, the samples the sequence numbers skipped since the last accepted one, and
    ``fills``, the control instants between the last accepted sample's time and this one's (the
    dropped samples the estimator is given: the times decide, the sequence numbers only order)."""

    sequence: int
    t: float
    y: tuple[float, ...]
    missing: int = 0
    fills: int = 0


class Gate:
    """Sorts the datagrams of one rig: an accepted :class:`Sample`, or a refusal counted by kind.

    Parameters
    ----------
    p : int
        Accelerometers per sample (the model's).
    period : float
        The control period in s: samples closer together than ``FLOOD_FRACTION`` of it are a flood.

    ``counts`` holds a counter for each of :data:`KINDS`; nothing else grows.

    Examples
    --------
    >>> g = Gate(1, 0.001)
    >>> g.admit(pack_sample(7, 0.0, [1.5]))
    Sample(sequence=7, t=0.0, y=(1.5,), missing=0, fills=0)
    >>> g.admit(pack_sample(7, 0.001, [1.5])), g.admit(b"junk"), g.admit(pack_sample(9, 0.002, [2.0]))
    (None, None, Sample(sequence=9, t=0.002, y=(2.0,), missing=1, fills=1))
    >>> {k: v for k, v in g.counts.items() if v}
    {'wrong_size': 1, 'repeated_sequence': 1, 'missing': 1}
    """

    def __init__(self, p: int, period: float) -> None:
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"the control period must be a finite time > 0 s, got {period}")
        self.format = sample_format(p)
        self.size = self.format.size
        self.period = period
        self.min_step = FLOOD_FRACTION * period
        self.max_gap = max(MAX_GAP, MAX_GAP_PERIODS * period)
        self.counts = dict.fromkeys(KINDS, 0)
        self.accepted = 0
        self.last_sequence: int | None = None
        self.last_t: float | None = None

    def admit(self, data) -> Sample | None:
        """The sample in ``data`` (bytes or a buffer), or None when it is refused (and counted)."""
        if len(data) != self.size:
            return self._refuse("wrong_size")
        sequence, t, *y = self.format.unpack(data)
        if not math.isfinite(t):
            return self._refuse("non_finite_t")
        missing = fills = 0
        if self.last_sequence is not None:
            if sequence == self.last_sequence:
                return self._refuse("repeated_sequence")
            if not after(sequence, self.last_sequence):
                return self._refuse("out_of_order")
            if not t > self.last_t:
                return self._refuse("decreasing_t")
            gap = t - self.last_t
            if gap < self.min_step:
                return self._refuse("flood")
            if gap > self.max_gap:
                return self._refuse("time_jump")
            fills = max(0, math.floor(gap / self.period + 0.5) - 1)
            missing = (sequence - self.last_sequence - 1) % SEQUENCE_MODULO
            self.counts["missing"] += missing
        if not all(math.isfinite(v) for v in y):
            self.counts["non_finite_acceleration"] += 1
            y = [v if math.isfinite(v) else math.nan for v in y]
        self.last_sequence, self.last_t = sequence, t
        self.accepted += 1
        return Sample(sequence, t, tuple(y), missing, fills)

    def timed_out(self) -> None:
        """Count a silence of the rig longer than the timeout."""
        self.counts["timeouts"] += 1

    def _refuse(self, kind: str) -> None:
        self.counts[kind] += 1
        return None
