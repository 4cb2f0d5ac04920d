"""recording.load() on damaged files, tried as a tester would: it raises RecordingError, never aborts.

Rerun decodes a file's Arrow payloads on a thread of its own; a payload whose buffer is declared
past the end of its data (one flipped bit can do it) made that thread panic, which aborts the
whole Python process (exit status 134, no exception to catch). The damaged files are therefore
read in a child process here, so that the test fails, not the test run, where that happens.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa

ROOT = Path(__file__).resolve().parents[1]

# Load each file named on the command line; print one JSON line per file: "loaded" and its point
# count, or the RecordingError's message.
_LOADER = """
import json, sys
from accfb_mujoco.recording.reader import RecordingError, load
for path in sys.argv[1:]:
    try:
        rec = load(path)
        print(json.dumps(["loaded", sum(t.size for t, _ in rec.series.values())]), flush=True)
    except RecordingError as exc:
        print(json.dumps(["RecordingError", str(exc)]), flush=True)
"""


def _load_in_child(paths: list[Path]) -> tuple[int, list]:
    done = subprocess.run(
        [sys.executable, "-c", _LOADER, *map(str, paths)],
        capture_output=True,
        text=True,
        timeout=300,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "RUST_LOG": "off"},
        cwd=ROOT,
    )
    return done.returncode, [json.loads(line) for line in done.stdout.splitlines()]


def _varint(b: bytes, i: int) -> tuple[int, int]:
    v = s = 0
    while True:
        c = b[i]
        i += 1
        v |= (c & 0x7F) << s
        s += 7
        if c < 0x80:
            return v, i


def _enc(v: int) -> bytes:
    out = bytearray()
    while True:
        c, v = v & 0x7F, v >> 7
        out.append(c | (0x80 if v else 0))
        if not v:
            return bytes(out)


def _buffer_past_its_data(raw: bytes) -> bytes:
    """The recording with one Arrow buffer of its first scalar chunk declared 2 TiB past its data.

    The message keeps its length (padded with an unknown protobuf field), so the footer's byte
    spans and CRC still hold: only the payload's decoding can find the damage.
    """
    off = 12  # "RRF2", version, options
    while True:
        kind, n = struct.unpack_from("<QQ", raw, off)
        body = raw[off + 16 : off + 16 + n]
        if kind == 2:  # an ArrowMsg
            i, fields = 0, {}
            while i < len(body):
                key, i = _varint(body, i)
                if key & 7 == 0:
                    fields[key >> 3], i = _varint(body, i)
                else:
                    size, i = _varint(body, i)
                    fields[key >> 3], i = body[i : i + size], i + size
            ipc = pa.Codec("lz4_raw").decompress(fields[5], decompressed_size=fields[3]).to_pybytes()
            if b"Scalars:scalars" in ipc:
                break
        off += 16 + n
    reader = pa.BufferReader(pa.py_buffer(ipc))
    pa.ipc.read_message(reader)  # the schema
    start = reader.tell()
    body_size = pa.ipc.read_message(reader).body.size  # the record batch
    meta_len = struct.unpack_from("<i", ipc, start + 4)[0]
    meta = bytearray(ipc[start + 8 : start + 8 + meta_len])
    for j in range(len(meta) - 16, -1, -8):  # the last buffer (offset, length): it ends the body
        o, length = struct.unpack_from("<qq", meta, j)
        if length > 0 and o % 8 == 0 and body_size - 64 <= o + length <= body_size:
            struct.pack_into("<q", meta, j, o + (1 << 41))
            break
    else:
        raise AssertionError("no buffer descriptor found in the record batch's metadata")
    ipc = ipc[: start + 8] + bytes(meta) + ipc[start + 8 + meta_len :]
    packed = pa.Codec("lz4_raw").compress(ipc, asbytes=True)
    out = _enc(1 << 3 | 2) + _enc(len(fields[1])) + fields[1]  # store id
    out += _enc(2 << 3) + _enc(2) + _enc(3 << 3) + _enc(len(ipc)) + _enc(4 << 3) + _enc(1)  # LZ4, size, IPC
    out += _enc(5 << 3 | 2) + _enc(len(packed)) + packed
    pad = n - len(out) - 1  # an unknown field 15 fills the rest: tag, length, zeros
    while 1 + len(_enc(pad)) + pad > n - len(out):
        pad -= 1
    out += _enc(15 << 3 | 2) + _enc(pad) + bytes(pad)
    assert len(out) == n
    return raw[:off] + struct.pack("<QQ", 2, n) + out + raw[off + 16 + n :]


def test_a_buffer_declared_past_its_data_is_a_recording_error_not_an_abort(tmp_path, figures_dir):
    good = (figures_dir / "fig2_noise_free.rrd").read_bytes()
    bad = tmp_path / "buffer_past_its_data.rrd"
    bad.write_bytes(_buffer_past_its_data(good))
    status, results = _load_in_child([bad])
    assert status == 0, f"the reading process ended with status {status} (-6, SIGABRT: Rerun's decoder panicked)"
    assert results[0][0] == "RecordingError"
    assert "a damaged Rerun recording" in results[0][1] and "does not decode" in results[0][1]


def test_cut_at_every_eighth_and_bits_flipped_anywhere_load_whole_or_raise(tmp_path, figures_dir):
    """No damage aborts the reader or loads part of a recording: each file loads whole, or is refused."""
    good_path = figures_dir / "fig3_snr25.rrd"
    good = good_path.read_bytes()
    rng = np.random.default_rng(17)
    files = []
    for i in range(1, 8):
        files.append(tmp_path / f"cut_{i}_of_8.rrd")
        files[-1].write_bytes(good[: len(good) * i // 8])
    for pos in rng.integers(0, len(good), 60):
        flipped = bytearray(good)
        flipped[pos] ^= 1 << int(rng.integers(0, 8))
        files.append(tmp_path / f"flip_{pos}.rrd")
        files[-1].write_bytes(bytes(flipped))
    status, results = _load_in_child([good_path, *files])
    assert status == 0, f"the reading process ended with status {status} after {len(results)} files"
    assert len(results) == 1 + len(files)
    whole = results[0][1]
    assert results[0][0] == "loaded" and whole > 1000
    for path, (outcome, detail) in zip(files, results[1:], strict=True):
        if path.name.startswith("cut_"):
            assert outcome == "RecordingError", path.name
        elif outcome == "loaded":
            assert detail == whole, f"{path.name}: loaded {detail} of {whole} points"
