"""frames.npz: the same arrays give the same bytes, whichever CPython's zipfile wrote them."""

from __future__ import annotations

import io
import struct
import zipfile

import numpy as np

from pcle_cli.trial import recorder
from pcle_cli.trial.recorder import write_npz

LOCAL_HEADER = struct.Struct("<4s5H3L2H")  # signature, version, flags, method, time, date, crc, sizes, name/extra lengths


def _arrays() -> dict[str, np.ndarray]:
    frames = (np.arange(6 * 17 * 19, dtype=np.int64) * 37 % 251).astype(np.uint8).reshape(6, 17, 19)
    return {"frames": frames, "index": np.arange(6, dtype=np.int64) * 10, "t_s": np.arange(6) / 60.0}


def _local_headers(data: bytes) -> list[tuple[int, ...]]:
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        offsets = [info.header_offset for info in zf.infolist()]
    return [LOCAL_HEADER.unpack_from(data, off)[1:] for off in offsets]


def test_write_npz_round_trips_through_numpy(tmp_path) -> None:
    arrays = _arrays()
    write_npz(tmp_path / "f.npz", arrays)
    with np.load(tmp_path / "f.npz") as got:
        assert sorted(got.files) == sorted(arrays)
        for name, value in arrays.items():
            assert got[name].dtype == value.dtype and np.array_equal(got[name], value)


def test_write_npz_writes_classic_entries_without_zip64_extras(tmp_path) -> None:
    """numpy's savez_compressed forces ZIP64 headers, whose bytes changed between CPython 3.11.2 and
    3.11.7 (the same run gave two frames.npz files); a classic entry has none of them."""
    write_npz(tmp_path / "f.npz", _arrays())
    data = (tmp_path / "f.npz").read_bytes()
    with zipfile.ZipFile(tmp_path / "f.npz") as zf:
        infos = zf.infolist()
    assert [i.filename for i in infos] == ["frames.npy", "index.npy", "t_s.npy"]
    for info, header in zip(infos, _local_headers(data)):
        version, _flags, method, _time, date, _crc, csize, usize, _name_n, extra_n = header
        assert version == 20 and method == zipfile.ZIP_STORED  # not 45 (ZIP64); stored: NPZ_DEFLATE_LEVEL None
        assert extra_n == 0 and info.extra == b""  # no ZIP64 extra field
        assert (csize, usize) == (info.compress_size, info.file_size) and usize < 0xFFFFFFFF
        assert date == (0 << 9) | (1 << 5) | 1  # 1980-01-01, like numpy's
        assert info.create_system == 3 and info.external_attr >> 16 == 0o100644


def test_write_npz_is_the_same_bytes_twice(tmp_path) -> None:
    write_npz(tmp_path / "a.npz", _arrays())
    write_npz(tmp_path / "b.npz", _arrays())
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()


def test_write_npz_uses_zip64_past_the_classic_limit(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(recorder, "NPZ_CLASSIC_MAX_BYTES", 100)
    arrays = _arrays()
    write_npz(tmp_path / "f.npz", arrays)
    versions = [h[0] for h in _local_headers((tmp_path / "f.npz").read_bytes())]
    assert versions == [45, 20, 20]  # frames (1,938 bytes) past the patched limit; the small ones classic
    with np.load(tmp_path / "f.npz") as got:
        assert all(np.array_equal(got[k], v) for k, v in arrays.items())


def test_write_npz_stores_by_default_and_deflates_at_a_given_level(tmp_path) -> None:
    """Stored by default (NPZ_DEFLATE_LEVEL None: the bytes are the arrays', whatever zlib); a given
    level deflates each entry at it (fails if the ZipInfo's level is not set: zipfile's default is 6)."""
    import zlib

    assert recorder.NPZ_DEFLATE_LEVEL is None
    frames = np.random.default_rng(0).integers(0, 256, (4, 64, 64), dtype=np.uint8)  # noise: the levels differ
    buf = io.BytesIO()
    np.lib.format.write_array(buf, frames, allow_pickle=False)
    write_npz(tmp_path / "s.npz", {"frames": frames})
    with zipfile.ZipFile(tmp_path / "s.npz") as zf:
        info = zf.getinfo("frames.npy")
        assert info.compress_type == zipfile.ZIP_STORED and info.compress_size == len(buf.getvalue())
        assert zf.read("frames.npy") == buf.getvalue()
    sizes = {}
    for level in (1, 6):
        z = zlib.compressobj(level, zlib.DEFLATED, -15)
        sizes[level] = len(z.compress(buf.getvalue()) + z.flush())
    assert sizes[1] != sizes[6]
    for level in (1, 6):
        write_npz(tmp_path / f"d{level}.npz", {"frames": frames}, deflate_level=level)
        with zipfile.ZipFile(tmp_path / f"d{level}.npz") as zf:
            info = zf.getinfo("frames.npy")
            assert info.compress_type == zipfile.ZIP_DEFLATED and info.compress_size == sizes[level]
        with np.load(tmp_path / f"d{level}.npz") as got:
            assert np.array_equal(got["frames"], frames)
