"""C3D reader and writer: real files against ezc3d's reference, round trips through our reader
and ezc3d, the three processor formats, long takes and malformed files."""


import numpy as np
import pytest
from c3d_reference import references

from core.errors import FileFormatError, InputError
from core.formats.c3d import ieee_to_vax, read_c3d, vax_to_ieee, write_c3d
from core.take import Take


def test_real_files_agree_with_the_ezc3d_reference(shared_data):
    # c3d/ and c3d-extra/ (the EVaRT file, which ezc3d misreads: c3d_reference.EZC3D_MISREADS)
    checked = set()
    for path, ref in references(shared_data):
        take = read_c3d(path)
        meta = take.metadata
        name = ref["file"]
        checked.add(path.parent.name)
        assert take.xyz.shape == (ref["frames"], ref["points"], 3), name
        assert take.rate == ref["rate"], name
        assert meta["source_units"] == ref["units"], name
        assert meta["processor"] == ref["processor"], name
        assert np.float32(meta["point_scale"]) == np.float32(ref["point_scale"]), name
        assert meta["original_labels"] == [s.strip() for s in ref["labels"][: ref["points"]]]
        assert len(set(take.labels)) == ref["points"], name
        valid = take.valid()
        assert valid.sum() == ref["valid_samples"], name
        sums_mm = take.xyz[valid].sum(axis=0) * 1000.0
        np.testing.assert_allclose(
            sums_mm, ref["sum_valid_xyz"], rtol=0, atol=abs(ref["point_scale"])
        )
        if "analog_channels" in ref:
            assert take.analog.n_channels == ref["analog_channels"], name
            assert take.analog.rate == ref["analog_rate"], name
            assert take.analog.n_samples == ref["analog_samples"], name
    assert checked == {"c3d", "c3d-extra"}


@pytest.mark.parametrize("pair", [("Eb015pi.c3d", "Eb015pr.c3d"), ("pc_int.c3d", "pc_real.c3d")])
def test_integer_and_float_twins_agree_sample_by_sample(shared_data, pair):
    a, b = (read_c3d(shared_data / "c3d" / name) for name in pair)
    scale = abs(a.metadata["point_scale"])
    assert a.metadata["storage"] == "integer" and b.metadata["storage"] == "float"
    np.testing.assert_array_equal(a.valid(), b.valid())
    assert np.nanmax(np.abs(a.xyz - b.xyz)) * 1000 <= scale
    np.testing.assert_array_equal(a.camera_mask, b.camera_mask)
    np.testing.assert_allclose(a.residual, b.residual, atol=1e-6, equal_nan=True)


def test_residual_word_follows_the_c3d_org_example(shared_data):
    # c3d.org "3D Data - Integer Format": word 0x3E10 = cameras 2..6, residual 16 x 0.0833333
    take = read_c3d(shared_data / "c3d" / "Eb015pi.c3d")
    assert take.camera_mask[0, 0] == 0x3E
    assert take.cameras[0, 0] == 5
    assert take.residual[0, 0] == pytest.approx(16 * 0.0833333, abs=1e-5)


def _synthetic(rng, n_frames=120, n_markers=9):
    xyz = rng.uniform(-2.5, 2.5, (n_frames, n_markers, 3))
    xyz[rng.random((n_frames, n_markers)) < 0.1] = np.nan
    residual = rng.uniform(0.02, 2.0, (n_frames, n_markers))
    residual[rng.random((n_frames, n_markers)) < 0.05] = 0.0  # interpolated samples
    mask = rng.integers(0, 128, (n_frames, n_markers)).astype(np.uint8)
    labels = [f"M{i}" for i in range(n_markers - 1)] + ["RHipAngles"]
    return Take(
        xyz=xyz,
        labels=labels,
        rate=120.0,
        first_frame=7,
        residual=residual,
        camera_mask=mask,
        cameras=np.zeros(mask.shape),
        metadata={
            "processing": {"gap_filling": {"max_gap": 10}, "filter": "butterworth 6 Hz"},
            "point_kinds": {"angles": ["RHipAngles"]},
            "y_screen": "+Z",
        },
    )


@pytest.mark.parametrize("processor", ["Intel", "DEC", "SGI"])
@pytest.mark.parametrize("storage", ["float", "integer"])
def test_round_trip_in_every_processor_format(tmp_path, rng_seed, processor, storage):
    take = _synthetic(np.random.default_rng(rng_seed))
    path = tmp_path / "take.c3d"
    write_c3d(path, take, processor=processor, storage=storage)
    back = read_c3d(path)
    scale = abs(back.metadata["point_scale"])
    assert back.metadata["processor"] == processor
    assert back.metadata["storage"] == storage
    assert back.metadata["source_units"] == "mm"
    assert back.labels == take.labels
    assert back.rate == take.rate and back.first_frame == take.first_frame
    np.testing.assert_array_equal(back.valid(), take.valid())
    tolerance = 3e-7 * 2.5 if storage == "float" else scale / 2000 + 1e-12
    assert np.nanmax(np.abs(back.xyz - take.xyz)) <= tolerance
    small = take.residual < scale / 2  # stored as one step, never as 0 ("interpolated")
    expected = np.where(small & (take.residual > 0), scale, take.residual)
    assert np.nanmax(np.abs(back.residual - expected)) <= scale / 2 + 1e-6
    interpolated = take.valid() & (take.residual == 0)
    assert np.all(back.residual[interpolated] == 0)
    assert np.all(back.residual[take.valid() & (take.residual > 0)] > 0)
    np.testing.assert_array_equal(back.camera_mask, np.where(take.valid(), take.camera_mask, 0))
    np.testing.assert_array_equal(
        back.cameras, np.unpackbits(back.camera_mask[..., None], -1).sum(-1)
    )
    assert back.metadata["processing"] == take.metadata["processing"]
    assert back.metadata["non_marker_labels"] == ["RHipAngles"]
    manufacturer = back.metadata["c3d_parameters"]["MANUFACTURER"]
    assert manufacturer["COMPANY"] == "PRIMAS for Blender"


def test_dec_and_sgi_copies_of_a_real_intel_file_read_equal(shared_data, tmp_path):
    for name in ("Eb015pr.c3d", "pc_int.c3d"):
        original = read_c3d(shared_data / "c3d" / name)
        copies = []
        for processor in ("Intel", "DEC", "SGI"):
            write_c3d(tmp_path / f"{processor}.c3d", original, processor=processor)
            copies.append(read_c3d(tmp_path / f"{processor}.c3d"))
        for copy in copies:
            np.testing.assert_array_equal(copy.xyz, copies[0].xyz)
            np.testing.assert_array_equal(copy.camera_mask, original.camera_mask)
            assert copy.labels == original.labels
        assert np.nanmax(np.abs(copies[0].xyz - original.xyz)) < 1e-6  # float32 of mm


def _intel_float_file_as(data: bytes, processor: int) -> bytes:
    """A byte-level copy of an Intel float-storage C3D file in the DEC (85) or SGI (86) formats.

    Independent of our writer: every float (header scale and rate, float parameters, the
    whole data section) is re-encoded — as VAX F (``ieee_to_vax``) or big-endian IEEE — and,
    for SGI, every 16-bit integer the reader uses (header words, record offsets, int16
    parameters) is byte-swapped.
    """
    out = bytearray(data)

    def floats(at, n):
        values = np.frombuffer(data, "<f4", n, at)
        out[at : at + 4 * n] = (
            ieee_to_vax(values) if processor == 85 else values.astype(">f4").tobytes()
        )

    def words(at, n):
        if processor == 86:
            out[at : at + 2 * n] = np.frombuffer(data, "<u2", n, at).astype(">u2").tobytes()

    words(2, 5)
    floats(12, 1)
    words(16, 2)
    floats(20, 1)
    start = (data[0] - 1) * 512
    out[start + 3] = processor
    pos = start + 4
    while True:
        name_len, gid = np.frombuffer(data, np.int8, 2, pos)
        if name_len == 0:
            break
        q = pos + 2 + abs(int(name_len))
        offset = int(np.frombuffer(data, "<u2", 1, q)[0])
        words(q, 1)
        if gid > 0:
            kind, ndim = int(np.int8(np.uint8(data[q + 2]).view(np.int8))), data[q + 3]
            count = int(np.prod(list(data[q + 4 : q + 4 + ndim])))
            first = q + 4 + ndim
            if kind == 4:
                floats(first, count)
            elif kind == 2:
                words(first, count)
        if offset == 0:
            break
        pos = q + offset
    data_start = int(np.frombuffer(data, "<u2", 1, 16)[0])
    begin = (data_start - 1) * 512
    floats(begin, (len(data) - begin) // 4)
    return bytes(out)


@pytest.mark.parametrize("processor", [85, 86])
def test_dec_and_sgi_conversions_of_a_real_file_read_equal(shared_data, tmp_path, processor):
    original_path = shared_data / "c3d" / "Eb015pr.c3d"
    original = read_c3d(original_path)
    path = tmp_path / f"converted-{processor}.c3d"
    path.write_bytes(_intel_float_file_as(original_path.read_bytes(), processor))
    copy = read_c3d(path)
    assert copy.metadata["processor"] == {85: "DEC", 86: "SGI"}[processor]
    assert copy.labels == original.labels and copy.rate == original.rate
    np.testing.assert_array_equal(copy.xyz, original.xyz)
    np.testing.assert_array_equal(copy.residual, original.residual)
    np.testing.assert_array_equal(copy.camera_mask, original.camera_mask)
    for group, params in original.metadata["c3d_parameters"].items():
        for name, value in params.items():
            np.testing.assert_array_equal(
                np.asarray(copy.metadata["c3d_parameters"][group][name], dtype=object),
                np.asarray(value, dtype=object),
                err_msg=f"{group}:{name}",
            )
    if processor == 85:
        ezc3d = pytest.importorskip("ezc3d")
        points = ezc3d.c3d(str(path))["data"]["points"]
        np.testing.assert_allclose(points[:3].transpose(2, 1, 0) / 1000, copy.xyz, atol=1e-9)


def test_vax_f_float_encoding():
    # VAX F: sign, exponent bias 128, 0.1f mantissa; high word first: 1.0 = 0x4080 0x0000
    assert ieee_to_vax([1.0]) == bytes([0x80, 0x40, 0, 0])
    assert ieee_to_vax([-1.0]) == bytes([0x80, 0xC0, 0, 0])
    assert ieee_to_vax([0.5]) == bytes([0x00, 0x40, 0, 0])
    assert ieee_to_vax([0.0]) == bytes(4)
    values = np.random.default_rng(3).normal(0, 1e3, 1000).astype(np.float32)
    np.testing.assert_array_equal(vax_to_ieee(ieee_to_vax(values)), values)


def test_ezc3d_reads_our_files_equal(tmp_path, rng_seed):
    ezc3d = pytest.importorskip("ezc3d")
    take = _synthetic(np.random.default_rng(rng_seed + 1))
    for processor in ("Intel", "DEC"):  # ezc3d 1.7 does not read SGI/MIPS files
        for storage in ("float", "integer"):
            path = tmp_path / f"{processor}-{storage}.c3d"
            write_c3d(path, take, processor=processor, storage=storage)
            ours = read_c3d(path)
            theirs = ezc3d.c3d(str(path))
            points = theirs["data"]["points"]  # (4, K, F) in mm
            xyz = points[:3].transpose(2, 1, 0) / 1000.0
            np.testing.assert_array_equal(np.isnan(xyz[..., 0]), ~ours.valid())
            np.testing.assert_allclose(xyz, ours.xyz, rtol=0, atol=1e-12, equal_nan=True)
            point = theirs["parameters"]["POINT"]
            assert [s.strip() for s in point["LABELS"]["value"]] == take.labels
            assert point["RATE"]["value"][0] == take.rate
            assert point["UNITS"]["value"] == ["mm"]
            # ezc3d reads the residual word's two bytes swapped (its "residual" is the high
            # byte, pyomeca/ezc3d#386); undo that to compare residuals and camera masks
            meta = theirs["data"]["meta_points"]
            scale = abs(ours.metadata["point_scale"])
            valid = ours.valid()
            their_residual = meta["residuals"][0].T
            assert np.all(their_residual[~valid] < 0)
            np.testing.assert_allclose(their_residual[valid] / scale, ours.camera_mask[valid])
            low = np.round(np.nan_to_num(ours.residual, nan=0) / scale).astype(np.uint8) & 0x7F
            bits = np.unpackbits(low[..., None], axis=-1, bitorder="little")[..., :7]
            np.testing.assert_array_equal(
                meta["camera_masks"].transpose(2, 1, 0)[valid], bits[valid]
            )


def test_more_than_65535_frames(tmp_path):
    n_frames = 70_000
    xyz = np.random.default_rng(5).uniform(-1, 1, (n_frames, 2, 3))
    xyz[65_534:65_540, 1] = np.nan
    take = Take(xyz=xyz, labels=["a", "b"], rate=200.0)
    path = tmp_path / "long.c3d"
    write_c3d(path, take)
    back = read_c3d(path)
    assert back.n_frames == n_frames and back.first_frame == 1
    np.testing.assert_array_equal(back.valid(), take.valid())
    assert np.nanmax(np.abs(back.xyz - xyz)) < 1e-6
    ezc3d = pytest.importorskip("ezc3d")
    assert ezc3d.c3d(str(path))["data"]["points"].shape == (4, 2, n_frames)


def test_analog_data_between_the_frames_is_read(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [100]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ("p", "q")
    c3d["parameters"]["ANALOG"]["RATE"]["value"] = [1000]
    c3d["parameters"]["ANALOG"]["LABELS"]["value"] = ("emg1", "emg2", "emg3")
    rng = np.random.default_rng(11)
    points = np.ones((4, 2, 50))
    points[:3] = rng.uniform(-1000, 1000, (3, 2, 50))
    c3d["data"]["points"] = points
    c3d["data"]["analogs"] = rng.normal(size=(1, 3, 500))
    path = tmp_path / "analog.c3d"
    c3d.write(str(path))
    take = read_c3d(path)
    assert take.xyz.shape == (50, 2, 3)
    np.testing.assert_allclose(take.xyz * 1000, points[:3].transpose(2, 1, 0), atol=1e-3)
    assert take.analog.labels == ["emg1", "emg2", "emg3"] and take.analog.rate == 1000
    np.testing.assert_allclose(take.analog.samples, c3d["data"]["analogs"][0].T, rtol=1e-6)


def _patch(path, offset, value: bytes):
    data = bytearray(path.read_bytes())
    data[offset : offset + len(value)] = value
    path.write_bytes(bytes(data))


def test_malformed_files_are_refused(tmp_path):
    take = _synthetic(np.random.default_rng(2), n_frames=60)
    good = tmp_path / "good.c3d"
    write_c3d(good, take)
    data = good.read_bytes()

    cases = {}
    (tmp_path / "short.c3d").write_bytes(data[:300])
    cases["short.c3d"] = "truncated"
    first_frame_ends = (int.from_bytes(data[16:18], "little") - 1) * 512 + 9 * 16
    (tmp_path / "cut.c3d").write_bytes(data[: first_frame_ends - 1])  # no complete frame
    cases["cut.c3d"] = "not one complete frame; the file is truncated"
    (tmp_path / "notc3d.c3d").write_bytes(b"hello" + data[5:])
    cases["notc3d.c3d"] = "not a C3D"
    bad = tmp_path / "processor.c3d"
    bad.write_bytes(data)
    _patch(bad, 512 + 3, bytes([99]))
    cases["processor.c3d"] = "processor byte 99"
    bad = tmp_path / "type.c3d"
    bad.write_bytes(data)
    _patch(bad, data.index(b"USED") + 6, bytes([7]))
    cases["type.c3d"] = "data type 7"
    bad = tmp_path / "zero.c3d"
    bad.write_bytes(data)
    frames = data.index(b"FRAMES")
    _patch(bad, frames + 6 + 4, bytes(2))  # POINT:FRAMES value (after offset, type, dims)
    cases["zero.c3d"] = "no frames"
    for name, message in cases.items():
        with pytest.raises(FileFormatError, match=message):
            read_c3d(tmp_path / name)


def test_failed_write_keeps_the_existing_file(tmp_path):
    take = _synthetic(np.random.default_rng(4))
    path = tmp_path / "keep.c3d"
    write_c3d(path, take)
    before = path.read_bytes()
    with pytest.raises(InputError, match="do not fit 16 bits"):
        write_c3d(path, take, storage="integer", scale=0.01)
    with pytest.raises(InputError, match="processor"):
        write_c3d(path, take, processor="PDP-11")
    assert path.read_bytes() == before


def test_units_are_converted_and_recorded(tmp_path):
    take = _synthetic(np.random.default_rng(8), n_frames=5)
    path = tmp_path / "units.c3d"
    write_c3d(path, take)
    data = bytearray(path.read_bytes())
    at = data.index(b"UNITS")  # name, offset(2), type(1), ndim(1), dim(1), "mm"
    assert data[at + 10 : at + 12] == b"mm"
    data[at + 10 : at + 12] = b"cm"
    path.write_bytes(bytes(data))
    back = read_c3d(path)
    assert back.metadata["source_units"] == "cm"
    np.testing.assert_allclose(back.xyz, take.xyz * 10, rtol=1e-6, equal_nan=True)


def test_more_than_255_labels_use_labels2(tmp_path):
    n_markers = 300
    xyz = np.random.default_rng(9).uniform(-1, 1, (3, n_markers, 3))
    take = Take(xyz=xyz, labels=[f"marker{i:03d}" for i in range(n_markers)], rate=60)
    path = tmp_path / "many.c3d"
    write_c3d(path, take)
    back = read_c3d(path)
    assert back.labels == take.labels
    point = back.metadata["c3d_parameters"]["POINT"]
    assert len(point["LABELS"]) == 255 and len(point["LABELS2"]) == 45
    ezc3d = pytest.importorskip("ezc3d")
    point = ezc3d.c3d(str(path))["parameters"]["POINT"]
    labels = point["LABELS"]["value"] + point["LABELS2"]["value"]
    assert [s.strip() for s in labels] == take.labels
