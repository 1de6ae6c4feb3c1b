"""Bad record files and unusable output folders: one line naming the file, exit 2; folders go on."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest

from app.errors import RecordError
from app.record.hdf5 import read_record
from tests.conftest import cli, run_args

SHORT = ["--set", "experiment.measurement_s=4", "--set", "experiment.M_s=2"]
SHORT += ["--set", "experiment.steady_state_s=2"]


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("good")
    cli(*run_args(out, G="5.88", realization="4", fast=True, extra=SHORT))
    return next(out.glob("*.h5"))


def _schema_one(f: h5py.File) -> None:
    f.attrs["schema_version"] = "one"


def _no_display(f: h5py.File) -> None:
    del f.attrs["display"]


def _text_G(f: h5py.File) -> None:
    f.attrs["G"] = "fast"


def _t_as_text(f: h5py.File) -> None:
    n = f["t"].shape[0]
    del f["t"]
    f.create_dataset("t", data=np.array(["x"] * n, dtype=object), dtype=h5py.string_dtype())


def _e_2d(f: h5py.File) -> None:
    n = f["e"].shape[0]
    del f["e"]
    f["e"] = np.zeros((n, 2))


def _rate_0(f: h5py.File) -> None:
    f.attrs["rate_hz"] = 0


def _t_nan(f: h5py.File) -> None:
    f["t"][...] = np.nan


BAD: dict[str, tuple[Callable[[h5py.File], None], str]] = {
    "schema": (_schema_one, "attribute schema_version 'one': expected an integer >= 1"),
    "attr": (_no_display, "attribute display missing"),
    "type": (_text_G, "attribute G 'fast': expected a number"),
    "dtype": (_t_as_text, "dataset t holds object: expected numbers (f8)"),
    "shape": (_e_2d, "dataset e has shape"),
    "rate": (_rate_0, "attribute rate_hz 0: expected a rate > 0"),
}


def _bad(good: Path, folder: Path, edit: Callable[[h5py.File], None]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    dst = folder / f"bad_{edit.__name__.strip('_')}.h5"
    shutil.copyfile(good, dst)
    with h5py.File(dst, "r+") as f:
        edit(f)
    return dst


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_record_is_one_line_and_exit_2(good: Path, tmp_path: Path, name: str) -> None:
    edit, message = BAD[name]
    bad = _bad(good, tmp_path, edit)
    with pytest.raises(RecordError) as info:
        read_record(bad)
    assert str(info.value).startswith(f"{bad}: ") and message in str(info.value)
    for args in (
        ["analyze", str(bad), "--out", str(tmp_path / "rep"), "--no-plots"],
        ["verify", str(bad)],
        ["snapshot", "--record", str(bad), "--tick", "0", "--out", str(tmp_path / "s.png")],
    ):
        p = cli(*args, check=False)
        assert p.returncode == 2, (args, p.stderr)
        assert "Traceback" not in p.stderr and str(bad) in p.stderr, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1


def test_analyze_dir_skips_bad_files_naming_each(good: Path, tmp_path: Path) -> None:
    recs = tmp_path / "recs"
    recs.mkdir()
    shutil.copyfile(good, recs / good.name)
    bads = [_bad(good, recs, edit) for edit, _m in BAD.values()]
    bads.append(_bad(good, recs, _t_nan))
    (recs / "junk.h5").write_bytes(b"\0" * 100)
    bads.append(recs / "junk.h5")
    rep = tmp_path / "rep"
    p = cli("analyze", str(recs), "--out", str(rep), "--no-plots")
    assert "analysed 1 records" in p.stdout and f"{len(bads)} skipped" in p.stdout
    report = (rep / "report.md").read_text()
    for b in bads:
        assert f"skipped {b}: " in p.stderr
        assert f"- `{b}`: " in report
    assert "t has no finite sample (all NaN)" in p.stderr
    assert "rate_hz 0" in p.stderr
    strict = cli("analyze", str(recs), "--out", str(tmp_path / "rep2"), "--strict", check=False)
    assert strict.returncode == 2 and "--strict: 8 file(s) cannot be analysed" in strict.stderr
    assert not (tmp_path / "rep2" / "runs.csv").exists()


def test_recover_dir_skips_unreadable_partials(tmp_path: Path) -> None:
    out = tmp_path / "out"
    cli(*run_args(out, fast=True, extra=SHORT))
    (out / "junk.h5.partial").write_bytes(b"\0" * 100)
    (out / "empty.h5.partial").write_bytes(b"")
    p = cli("recover", str(out))
    assert p.returncode == 0
    assert f"skipped {out / 'junk.h5.partial'}: not readable as HDF5" in p.stderr
    assert f"skipped {out / 'empty.h5.partial'}: " in p.stderr
    assert "2 of 2 partial records skipped" in p.stderr
    strict = cli("recover", "--strict", str(out), check=False)
    assert strict.returncode == 2
    named = cli("recover", str(out / "junk.h5.partial"), check=False)
    assert named.returncode == 2 and len(named.stderr.strip().splitlines()) == 1
    assert (out / "junk.h5.partial").exists()  # never removed: it may be somebody's data


@pytest.fixture
def read_only(tmp_path: Path) -> Iterator[Path]:
    """A folder nobody can write in (a read-only mount as root, a 0555 folder otherwise)."""
    ro = tmp_path / "ro"
    ro.mkdir()
    if os.geteuid() == 0:
        m = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(ro)],
                           capture_output=True)  # fmt: skip
        if m.returncode != 0:
            pytest.skip("cannot mount a read-only tmpfs")
        try:
            yield ro
        finally:
            subprocess.run(["umount", "-l", str(ro)], check=False)
    else:
        ro.chmod(0o555)
        yield ro
        ro.chmod(0o755)


def _out_cases(tmp_path: Path, ro: Path) -> dict[str, tuple[Path, str]]:
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    return {
        "file": (a_file, "is a file, expected a folder"),
        "under": (a_file / "sub", f"{a_file} is a file, expected a folder"),
        "readonly": (ro / "sub", "cannot create the folder"),
        # (a session creates its participant folder inside: "cannot create" there)
        "readonly_itself": (ro, "folder is not writable|cannot create the folder"),
    }


def test_unusable_out_is_exit_2_for_run_session_analyze(
    good: Path, tmp_path: Path, read_only: Path
) -> None:
    for name, (out, message) in _out_cases(tmp_path, read_only).items():
        for args in (
            run_args(out, fast=True, extra=SHORT),
            ["session", "--participant", "5", "--out", str(out), "--fast", "--auto",
             "--screen", "none", "--max-runs", "1", *SHORT],
            ["analyze", str(good), "--out", str(out), "--no-plots"],
        ):  # fmt: skip
            p = cli(*args, check=False)
            assert p.returncode == 2, (name, args[0], p.stderr)
            assert "Traceback" not in p.stderr, p.stderr
            assert any(m in p.stderr for m in message.split("|")), (name, args[0], p.stderr)
    assert (tmp_path / "a_file").read_text() == "x"


def test_snapshot_never_overwrites(good: Path, tmp_path: Path) -> None:
    img = tmp_path / "s.png"
    cli("snapshot", "--record", str(good), "--tick", "10", "--out", str(img))
    first = img.read_bytes()
    p = cli("snapshot", "--record", str(good), "--tick", "600", "--out", str(img), check=False)
    assert p.returncode == 2 and "never overwrites" in p.stderr
    assert img.read_bytes() == first
    assert sorted(x.name for x in tmp_path.iterdir()) == ["s.png"]
