"""The rig's datagram protocol: the byte layout, and the gate's sorting of every kind of bad traffic."""

from __future__ import annotations

import math
import re
import shutil
import struct
import subprocess
import sys

import numpy as np
import pytest
from commands import ROOT

from accfb_mujoco.numerics.udp_protocol import (
    KINDS,
    MAX_GAP,
    REPLY,
    Gate,
    after,
    pack_reply,
    pack_sample,
    sample_format,
    unpack_reply,
)

H = 0.001  # s


def test_the_layout_is_little_endian_without_padding():
    data = pack_sample(1, 0.5, [2.0, -3.0])
    assert len(data) == 12 + 8 * 2 == sample_format(2).size
    assert data == (1).to_bytes(4, "little") + struct.pack("<d", 0.5) + struct.pack("<dd", 2.0, -3.0)
    reply = pack_reply(7, -1.25)
    assert len(reply) == REPLY.size == 12
    assert reply == (7).to_bytes(4, "little") + struct.pack("<d", -1.25)
    assert unpack_reply(reply) == (7, -1.25)
    assert unpack_reply(reply + b"\0") is None
    assert pack_sample(2**32 + 3, 0.0, [0.0])[:4] == (3).to_bytes(4, "little")  # modulo 2^32


def test_sequence_numbers_compare_across_the_wrap():
    assert after(1, 0) and after(0, 2**32 - 1) and not after(0, 1) and not after(5, 5)


def counted(gate: Gate) -> dict[str, int]:
    return {k: v for k, v in gate.counts.items() if v}


def test_good_samples_pass_unchanged():
    g = Gate(2, H)
    for k in range(5):
        s = g.admit(pack_sample(k, k * H, [k * 1.0, -k * 1.0]))
        assert (s.sequence, s.t, s.y, s.missing, s.fills) == (k, k * H, (k * 1.0, -k * 1.0), 0, 0)
    assert counted(g) == {} and g.accepted == 5


@pytest.mark.parametrize(
    "datagram, kind",
    [
        (b"", "wrong_size"),
        (pack_sample(1, H, [0.0])[:-1], "wrong_size"),
        (pack_sample(1, H, [0.0]) + b"\0", "wrong_size"),
        (pack_sample(1, H, [0.0, 0.0]), "wrong_size"),  # two accelerometers for a model of one
        (pack_sample(1, math.nan, [0.0]), "non_finite_t"),
        (pack_sample(1, math.inf, [0.0]), "non_finite_t"),
        (pack_sample(10, 2 * H, [0.0]), "repeated_sequence"),
        (pack_sample(9, 2 * H, [0.0]), "out_of_order"),
        (pack_sample(11, H, [0.0]), "decreasing_t"),
        (pack_sample(11, 0.0, [0.0]), "decreasing_t"),
        (pack_sample(11, H * 1.0000001, [0.0]), "flood"),  # later, but by far less than half a period
        (pack_sample(11, 1.4 * H, [0.0]), "flood"),
        (pack_sample(11, H + MAX_GAP * 1.01, [0.0]), "time_jump"),
    ],
)
def test_each_kind_of_bad_traffic_is_refused_and_counted(datagram, kind):
    g = Gate(1, H)
    assert g.admit(pack_sample(10, H, [0.0])) is not None
    assert g.admit(datagram) is None
    assert counted(g) == {kind: 1}
    assert (g.last_sequence, g.last_t, g.accepted) == (10, H, 1)  # the refusal changed nothing else
    assert g.admit(pack_sample(11, 2 * H, [0.5])).y == (0.5,)  # and the next good sample passes


def test_missing_samples_and_bad_readings_are_remarked_not_refused():
    g = Gate(2, H)
    g.admit(pack_sample(0, 0.0, [0.0, 0.0]))
    s = g.admit(pack_sample(3, 3 * H, [math.inf, 1.0]))  # samples 1 and 2 lost, one reading bad
    assert s.missing == 2 and s.fills == 2 and math.isnan(s.y[0]) and s.y[1] == 1.0
    assert counted(g) == {"missing": 2, "non_finite_acceleration": 1}
    # the times decide the fills, the sequence numbers only the order (a rig may skip numbers)
    assert g.admit(pack_sample(100, 4 * H, [0.0, 0.0])).fills == 0
    assert g.admit(pack_sample(101, 5.6 * H, [0.0, 0.0])).fills == 1  # the nearest number of periods


def test_sequence_numbers_may_wrap():
    g = Gate(1, H)
    g.admit(pack_sample(2**32 - 1, 0.0, [0.0]))
    assert g.admit(pack_sample(0, H, [0.0])).missing == 0
    assert counted(g) == {}


def test_a_flood_of_random_traffic_leaves_the_state_as_small_as_it_was():
    rng = np.random.default_rng(19)
    g = Gate(1, H)
    before = (set(vars(g)), set(g.counts))
    for i in range(20_000):
        kind = i % 4
        if kind == 0:
            data = rng.bytes(int(rng.integers(0, 64)))
        elif kind == 1:
            data = pack_sample(int(rng.integers(0, 2**32)), float(rng.normal()), [float(rng.normal())])
        elif kind == 2:
            data = pack_sample(0, 0.0, [0.0])  # the same datagram again and again
        else:
            data = struct.pack("<Idd", int(rng.integers(0, 2**32)), *rng.normal(size=2).tolist())
        g.admit(data)
    assert (set(vars(g)), set(g.counts)) == before  # no attribute or counter appeared: nothing grows
    assert set(g.counts) == set(KINDS)
    assert sum(g.counts.values()) + g.accepted >= 20_000 - g.counts["missing"]


def test_a_long_control_period_fills_its_gaps_too():
    g = Gate(1, 2.0)  # s: one sample every 2 s
    g.admit(pack_sample(0, 0.0, [0.0]))
    assert g.admit(pack_sample(1, 2.0, [0.0])).fills == 0
    assert g.admit(pack_sample(3, 6.0, [0.0])).fills == 1
    assert g.admit(pack_sample(20, 27.0, [0.0])) is None and g.counts["time_jump"] == 1  # more than 10 periods


def test_the_gate_refuses_a_nonsensical_period():
    with pytest.raises(ValueError, match="control period"):
        Gate(1, 0.0)
    with pytest.raises(ValueError, match="at least one"):
        sample_format(0)


C_STUBS = """
double read_accelerometer(void) { return 0.0; }
void apply_force(double newtons) { (void)newtons; }
void wait_until(double t) { (void)t; }
"""


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_the_documented_c_client_compiles(tmp_path):
    text = (ROOT / "docs" / "udp.md").read_text(encoding="utf-8")
    code = re.findall(r"```c\n(.*?)```", text, flags=re.S)
    assert len(code) == 1 and len(code[0].splitlines()) <= 30
    src = tmp_path / "rig.c"
    src.write_text(code[0] + C_STUBS)
    done = subprocess.run(
        ["cc", "-std=c99", "-D_DEFAULT_SOURCE", "-Wall", "-Werror", "-o", str(tmp_path / "rig"), str(src)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    assert sys.byteorder == "little"  # the client copies the host's bytes: little-endian hosts only, as it says
