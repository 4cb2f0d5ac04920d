"""accfb-estimate and read_log(): logs that are too large, damaged or ambiguous get one line, before memory is spent."""

import io
import struct
import warnings
import zipfile

import numpy as np
import pytest
from commands import call

from accfb_mujoco.cli.estimate import main
from accfb_mujoco.numerics import logdata
from accfb_mujoco.numerics.logdata import LogError, read_log

PLANT = ["--mass", "1", "--damping", "2", "--stiffness", "4"]


def csv_log(path, rows=200, extra=""):
    t = (np.arange(rows) * 1e-3).tolist()
    lines = ["t,acceleration,force" + (",note" if extra else "")]
    lines += [f"{ti!r},{-0.4 * np.cos(2 * ti):.17g},0" + (f",{extra}" if extra else "") for ti in t]
    path.write_text("\n".join(lines) + "\n")
    return path


def npy_header(shape, dtype="<f8") -> bytes:
    """A version 1.0 .npy header declaring ``shape`` (the data may be missing)."""
    text = f"{{'descr': '{dtype}', 'fortran_order': False, 'shape': {tuple(shape)!r}, }}"
    text += " " * ((64 - (10 + len(text) + 1) % 64) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text.encode()


def zip_with(path, members: dict[str, bytes]):
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def test_the_declared_size_of_an_npz_is_checked_before_it_is_loaded(tmp_path):
    # 1e9 float64 rows declared (7.5 GiB per array), 64 bytes stored: refused from the headers alone
    huge = {f"{c}.npy": npy_header((10**9,)) for c in ("t", "acceleration", "force")}
    path = zip_with(tmp_path / "huge.npz", huge)
    with pytest.raises(LogError, match=r"t \(1000000000,\).*need about .* of memory.*budget of 1 GiB"):
        read_log(path, max_bytes=2**30)


def test_a_pipe_or_device_that_never_ends_is_refused_within_the_budget():
    with pytest.raises(LogError, match="/dev/zero sent more than .* and had not ended"):
        read_log("/dev/zero", max_bytes=logdata.LOG_FIXED_BYTES + 3 * 2**20)


def test_a_large_csv_is_refused_from_its_size_and_rows(tmp_path):
    path = csv_log(tmp_path / "log.csv", rows=20_000)
    need = logdata.csv_bytes(path.stat().st_size, 20_002)
    assert read_log(path, max_bytes=need).t.size == 20_000
    with pytest.raises(LogError, match="needs about .* of memory to read and estimate, over the budget"):
        read_log(path, max_bytes=need - 2_000_000)


def test_long_cells_are_read_or_refused_in_one_line(tmp_path):
    long = "x" * 200_000  # past the csv module's default 131072-character field limit
    log = read_log(csv_log(tmp_path / "ignored.csv", extra=long))
    assert log.ignored == ("note",) and log.t.size == 200
    path = tmp_path / "data.csv"
    path.write_text("t,acceleration,force\n0,0,0\n0.001," + "1" * 200_000 + ",0\n")
    with pytest.raises(LogError, match="acceleration must be finite"):
        read_log(path)


def test_ambiguous_cells_and_headers(tmp_path):
    path = tmp_path / "under.csv"
    path.write_text("t,acceleration,force\n0,0,0\n0.001,1_000,0\n")
    with pytest.raises(LogError, match=r"line 3 \(row 1\), column 'acceleration': not a number: '1_000'"):
        read_log(path)
    pk = tmp_path / "pk.csv"  # a header that starts with "PK" is CSV, not a zip archive
    pk.write_text("PKG,t,acceleration,force\n1,0,0,0\n1,0.001,0.1,0\n")
    assert read_log(pk).ignored == ("PKG",)


def test_npz_members_must_be_arrays_and_durations_have_units(tmp_path):
    with pytest.raises(LogError, match="member 'readme.txt' is not a numpy array"):
        read_log(zip_with(tmp_path / "text.npz", {"readme.txt": b"hello", "t.npy": npy_header((0,))}))
    t = np.arange(200) * 1e-3
    a = -0.4 * np.cos(2 * t)
    buffer = io.BytesIO()
    np.savez(buffer, t=np.round(t * 1000).astype("timedelta64[ms]"), acceleration=a, force=np.zeros_like(t))
    (tmp_path / "ms.npz").write_bytes(buffer.getvalue())
    assert np.array_equal(read_log(tmp_path / "ms.npz").t, np.round(t * 1000) / 1000)
    buffer = io.BytesIO()
    np.savez(buffer, t=t, acceleration=a.astype("timedelta64[s]"), force=np.zeros_like(t))
    (tmp_path / "bad.npz").write_bytes(buffer.getvalue())
    with pytest.raises(LogError, match="'acceleration' holds durations"):
        read_log(tmp_path / "bad.npz")


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--memory-budget", "0.001"], "than the budget of 1.02 MiB"),
        (["--memory-budget", "-1"], "--memory-budget must be a positive number"),
    ],
)
def test_the_command_refuses_in_one_line(tmp_path, capsys, extra, message):
    out = tmp_path / "est.csv"
    code, _, err = call(main, [str(csv_log(tmp_path / "log.csv")), *PLANT, "--out-csv", str(out), *extra], capsys)
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_a_budget_past_any_machine_is_no_limit(tmp_path, capsys):
    out = tmp_path / "est.csv"
    code, text, err = call(
        main, [str(csv_log(tmp_path / "log.csv")), *PLANT, "--out-csv", str(out), "--memory-budget", "1e308"], capsys
    )
    assert code == 0 and out.is_file() and not err, err


@pytest.mark.parametrize(
    ("plant", "message"),
    [
        (["--mass", "1", "--damping", "2", "--stiffness", "1e308"], "overflowed double precision"),
        (["--mass", "1", "--damping", "2", "--stiffness", "4", "--t-max", "0.2", "--eps", "0.05"], None),
    ],
)
def test_meaningless_estimates_are_refused_not_written(tmp_path, capsys, plant, message):
    out = tmp_path / "est.csv"
    code, _, err = call(main, [str(csv_log(tmp_path / "log.csv")), *plant, "--out-csv", str(out)], capsys)
    if message is None:  # the control: the same log with a sane plant is written, and no numpy warning shows
        assert code == 0 and out.is_file() and not err, err
        return
    # the conditioning check may warn first (k = 1e308 is also nearly unobservable); the error is the last line
    assert code == 2 and message in err[-1] and all("Traceback" not in line for line in err), err
    assert not out.exists()


def test_cr_only_lines_are_rows(tmp_path):
    path = tmp_path / "cr.csv"
    lines = ["t,acceleration,force"] + [f"{k * 1e-3!r},0.1,0" for k in range(200)]
    path.write_bytes("\r".join(lines).encode() + b"\r")  # old Mac line endings
    assert read_log(path).t.size == 200


def test_a_damaged_compressed_npz_is_one_line(tmp_path):
    t = np.arange(2000) * 1e-3
    buffer = io.BytesIO()
    np.savez_compressed(buffer, t=t, acceleration=np.cos(t), force=np.zeros_like(t))
    data = bytearray(buffer.getvalue())
    data[200:220] = bytes(20)  # inside the first member's deflated stream
    (tmp_path / "bad.npz").write_bytes(bytes(data))
    with pytest.raises(LogError, match="nor a readable NPZ file: Error -3 while decompressing"):
        read_log(tmp_path / "bad.npz")


def test_an_ignored_npz_member_is_not_loaded_and_item_sizes_count(tmp_path):
    t = np.arange(200) * 1e-3
    big = {"t": t, "acceleration": np.cos(t), "force": np.zeros_like(t), "junk": np.zeros(300, dtype="S1000000")}
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **big)  # 300 MB declared, a few kB stored
    (tmp_path / "junk.npz").write_bytes(buffer.getvalue())
    log = read_log(tmp_path / "junk.npz", max_bytes=logdata.LOG_FIXED_BYTES + 5 * 2**20)
    assert log.ignored == ("junk",) and log.t.size == 200
    budget = int(10.1 * 2**30)  # between the cost of 1e7 float64 rows (9.96 GiB) and of complex128 (10.2 GiB)
    for dtype, message in (("<c16", "need about 10.2 GiB"), ("<f8", "nor a readable NPZ file")):
        path = tmp_path / f"wide{dtype[1:]}.npz"  # headers only: the data is missing
        zip_with(path, {f"{c}.npy": npy_header((10**7,), dtype) for c in ("t", "acceleration", "force")})
        with pytest.raises(LogError, match=message):
            read_log(path, max_bytes=budget)


def test_npz_members_twice_unitless_durations_bools_and_huge_integers_are_refused(tmp_path):
    t = np.arange(200) * 1e-3
    a = np.cos(t)
    twice = tmp_path / "twice.npz"
    with zipfile.ZipFile(twice, "w") as z, warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # zipfile's own "Duplicate name": the damage made here
        for name, arr in (("t", t), ("t", t * 2), ("acceleration", a), ("force", 0 * t)):
            buffer = io.BytesIO()
            np.save(buffer, arr)
            z.writestr(f"{name}.npy", buffer.getvalue())
    with pytest.raises(LogError, match="'t.npy' appears twice"):
        read_log(twice)
    cases = {
        "generic": (dict(t=np.arange(200).astype("timedelta64")), "durations with no unit"),
        "bool": (dict(acceleration=a > 0), "must hold real numbers"),
        "huge": (dict(t=np.arange(200, dtype=np.int64) + 2**62), "beyond 2\\^53"),
    }
    for name, (change, message) in cases.items():
        buffer = io.BytesIO()
        np.savez(buffer, **({"t": t, "acceleration": a, "force": 0 * t} | change))
        (tmp_path / f"{name}.npz").write_bytes(buffer.getvalue())
        with pytest.raises(LogError, match=message):
            read_log(tmp_path / f"{name}.npz")
