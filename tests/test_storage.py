"""Model archives: exact round trips, and clear refusals of bad files."""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skillcell.errors import SkillcellError
from skillcell.models.frames import Frame, Layout, project
from skillcell.models.hsmm import fit_tphsmm
from skillcell.models.storage import FORMAT_VERSION, load_model, read_manifest, save_model


@pytest.fixture(scope="module")
def tphsmm():
    rng = np.random.default_rng(3)
    layout = Layout.pose_and(1)
    demos = []
    for _ in range(3):
        frames = [Frame.from_pose(np.r_[rng.uniform(-1, 1, 3), q / np.linalg.norm(q)], layout)
                  for q in rng.normal(size=(2, 4))]
        t = np.linspace(0, 1, 30)[:, None]
        local = np.r_[0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0, 0.04]
        x = (1 - t) * frames[0].to_world(local) + t * frames[1].to_world(local)
        x[:, 3:7] /= np.linalg.norm(x[:, 3:7], axis=1, keepdims=True)
        demos.append(project(x + rng.normal(0, 1e-3, x.shape), frames))
    return fit_tphsmm(demos, 4, layout).model


def _models(tphsmm):
    gmm = tphsmm.tpgmm.in_frames([Frame.identity(8), Frame.identity(8)])
    return {"gmm": gmm, "tpgmm": tphsmm.tpgmm, "tphsmm": tphsmm}


def _arrays(model):
    if hasattr(model, "chain"):
        c = model.chain
        return [*_arrays(model.tpgmm), c.log_initial, c.log_transition, c.log_exit,
                c.duration_mean, c.duration_std, np.array(c.max_duration)]
    return [model.weights, model.means, model.covariances]


@pytest.mark.parametrize("kind", ["gmm", "tpgmm", "tphsmm"])
def test_round_trip_is_bit_exact(tmp_path, tphsmm, kind):
    model = _models(tphsmm)[kind]
    path = save_model(tmp_path / f"{kind}.zip", model, meta={"seed": 3})
    loaded = load_model(path, kind=kind)
    assert type(loaded) is type(model)
    assert loaded.layout == model.layout
    for a, b in zip(_arrays(model), _arrays(loaded), strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert np.array_equal(a, b)  # exact, -inf included
    assert read_manifest(path)["meta"] == {"seed": 3}


def _rewrite(src, dst, *, manifest=None, members=None):
    """Copy an archive, replacing the manifest (a function of it) or members (name -> bytes)."""
    with zipfile.ZipFile(src) as z:
        content = {n: z.read(n) for n in z.namelist()}
    if manifest is not None:
        content["manifest.json"] = json.dumps(manifest(json.loads(content["manifest.json"])))
    content.update(members or {})
    with zipfile.ZipFile(dst, "w") as z:
        for name, blob in content.items():
            z.writestr(name, blob)
    return dst


@pytest.fixture
def archive(tmp_path, tphsmm):
    return save_model(tmp_path / "model.zip", tphsmm)


def _refused(path, *words, kind=None):
    with pytest.raises(SkillcellError) as info:
        load_model(path, kind=kind)
    text = str(info.value)
    assert str(path) in text
    for w in words:
        assert w in text, text
    return info.value


def test_missing_file_is_named(tmp_path):
    _refused(tmp_path / "nope.zip", "no such model archive")


def test_not_a_zip(tmp_path):
    p = tmp_path / "model.zip"
    p.write_text("hello")
    _refused(p, "not a zip file, or truncated")


def test_truncated_archive(archive):
    data = archive.read_bytes()
    archive.write_bytes(data[: len(data) // 2])
    _refused(archive, "truncated")


def test_corrupt_member_bytes(archive):
    data = bytearray(archive.read_bytes())
    with zipfile.ZipFile(archive) as z:
        info = z.getinfo("arrays/means.npy")
    # flip bytes inside the compressed data of one member: CRC or checksum must catch it
    start = info.header_offset + 30 + len(info.filename) + len(info.extra) + 8
    for i in range(start, start + 16):
        data[i] ^= 0xFF
    archive.write_bytes(bytes(data))
    _refused(archive, "means")


def test_altered_array_fails_checksum(tmp_path, archive):
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.full((4,), 0.25))
    bad = _rewrite(archive, tmp_path / "bad.zip", members={"arrays/weights.npy": buf.getvalue()})
    err = _refused(bad, "checksum")
    assert err.field == "/arrays/weights/sha256"


def test_other_format_version_is_refused(tmp_path, archive):
    bad = _rewrite(archive, tmp_path / "v2.zip",
                   manifest=lambda m: m | {"format_version": FORMAT_VERSION + 1})
    err = _refused(bad, f"format version {FORMAT_VERSION + 1} is not supported")
    assert err.field == "/format_version"


def test_manifest_schema_violation_names_the_field(tmp_path, archive):
    def drop_dtype(m):
        del m["arrays"]["means"]["dtype"]
        return m
    err = _refused(_rewrite(archive, tmp_path / "s.zip", manifest=drop_dtype), "schema", "dtype")
    assert err.field == "/arrays/means"


def test_manifest_not_json(tmp_path, archive):
    bad = _rewrite(archive, tmp_path / "j.zip", members={"manifest.json": b"{not json"})
    _refused(bad, "not valid JSON")


def test_missing_array_member(tmp_path, archive):
    with zipfile.ZipFile(archive) as z:
        content = {n: z.read(n) for n in z.namelist() if n != "arrays/log_exit.npy"}
    p = tmp_path / "m.zip"
    with zipfile.ZipFile(p, "w") as z:
        for n, b in content.items():
            z.writestr(n, b)
    _refused(p, "no arrays/log_exit.npy")


def test_shape_mismatch_with_manifest(tmp_path, archive):
    def wrong_shape(m):
        m["arrays"]["weights"]["shape"] = [5]
        return m
    err = _refused(_rewrite(archive, tmp_path / "sh.zip", manifest=wrong_shape), "shape")
    assert err.field == "/arrays/weights/shape"


def test_wrong_kind_is_refused(archive):
    err = _refused(archive, "expected a gmm model", kind="gmm")
    assert err.value == "tphsmm"


def test_arrays_of_an_invalid_model_are_refused(tmp_path, archive):
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.full((4,), 0.5))  # weights summing to 2
    blob = buf.getvalue()

    def fix_sha(m):
        m["arrays"]["weights"]["sha256"] = hashlib.sha256(blob).hexdigest()
        return m
    bad = _rewrite(archive, tmp_path / "inv.zip", manifest=fix_sha,
                   members={"arrays/weights.npy": blob})
    _refused(bad, "no valid tphsmm model", "weights")


@pytest.mark.parametrize("change, words, field", [
    (lambda m: m | {"format_version": float(FORMAT_VERSION + 1)}, ["format version"], "/format_version"),
    (lambda m: m | {"scalars": {"max_duration": 2.5}}, ["schema"], "/scalars/max_duration"),
    (lambda m: m | {"scalars": {"max_duration": 10 ** 9}}, ["schema"], "/scalars/max_duration"),
    (lambda m: m | {"layout": {"dim": 8, "pose_starts": [3]}}, ["layout", "does not fit"], "/layout"),
])
def test_bad_manifest_values_are_refused_with_their_field(tmp_path, archive, change, words, field):
    err = _refused(_rewrite(archive, tmp_path / "bad.zip", manifest=change), *words)
    assert err.field == field


def test_non_json_numbers_in_the_manifest_are_refused(tmp_path, archive):
    with zipfile.ZipFile(archive) as z:
        text = z.read("manifest.json").decode()
    text = text.replace('"max_duration": ', '"max_duration": Infinity, "x": ', 1)
    bad = _rewrite(archive, tmp_path / "inf.zip", members={"manifest.json": text.encode()})
    _refused(bad, "not valid JSON", "Infinity")


def test_save_that_fails_midway_keeps_the_old_archive(archive, tphsmm, monkeypatch):
    before = archive.read_bytes()
    calls = []
    real = zipfile.ZipFile.writestr

    def failing_writestr(self, name, data, *args, **kwargs):
        calls.append(name)
        if len(calls) == 2:
            raise OSError("disk full")
        return real(self, name, data, *args, **kwargs)

    monkeypatch.setattr(zipfile.ZipFile, "writestr", failing_writestr)
    with pytest.raises(OSError, match="disk full"):
        save_model(archive, tphsmm.tpgmm)
    assert len(calls) == 2                                 # it did fail half-way
    assert archive.read_bytes() == before
    assert [p.name for p in archive.parent.iterdir()] == [archive.name]


def test_saved_archive_has_ordinary_file_permissions(tmp_path, tphsmm):
    umask = os.umask(0o022)
    try:
        path = save_model(tmp_path / "m.zip", tphsmm)
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o644


def test_a_float_format_version_is_refused(tmp_path, archive):
    bad = _rewrite(archive, tmp_path / "v1.0.zip", manifest=lambda m: m | {"format_version": 1.0})
    assert _refused(bad, "format version 1.0").field == "/format_version"


def test_numbers_beyond_a_double_are_refused(tmp_path, archive):
    with zipfile.ZipFile(archive) as z:
        text = z.read("manifest.json").decode()
    text = text.replace('"max_duration": ', '"huge": 1e999, "max_duration": ', 1)
    bad = _rewrite(archive, tmp_path / "big.zip", members={"manifest.json": text.encode()})
    _refused(bad, "not valid JSON", "1e999")


def _with_array(src, dst, name, blob):
    """A copy of an archive whose array ``name`` is the .npy bytes ``blob``, its checksum fixed."""
    digest = hashlib.sha256(blob).hexdigest()

    def fix_sha(m):
        m["arrays"][name]["sha256"] = digest
        return m
    return _rewrite(src, dst, manifest=fix_sha, members={f"arrays/{name}.npy": blob})


def test_an_array_header_claiming_1e11_elements_is_refused_unallocated(tmp_path, archive):
    buf = io.BytesIO()   # a header alone: it used to be a MemoryError (745 GiB asked for)
    np.lib.format.write_array_header_1_0(
        buf, {"descr": "<f8", "fortran_order": False, "shape": (100000, 1000000)})
    bad = _with_array(archive, tmp_path / "big.zip", "weights", buf.getvalue() + bytes(64))
    err = _refused(bad, "header claims shape (100000, 1000000)", "the data are 64 bytes")
    assert err.field == "/arrays/weights"


def test_an_array_header_numpy_cannot_tokenise_is_refused(tmp_path, archive):
    with zipfile.ZipFile(archive) as z:   # found by tests/test_fuzz_files.py: a TokenError
        blob = bytearray(z.read("arrays/weights.npy"))
    blob[10:12] = b"{("
    err = _refused(_with_array(archive, tmp_path / "tok.zip", "weights", bytes(blob)),
                   "array is unreadable")
    assert err.field == "/arrays/weights"


@pytest.mark.parametrize("name, value", [("means", np.nan), ("covariances", np.inf),
                                         ("duration_mean", -np.inf), ("log_transition", np.inf),
                                         ("log_exit", np.nan)])
def test_non_finite_array_values_are_refused_by_index(tmp_path, archive, name, value):
    with zipfile.ZipFile(archive) as z:
        array = np.load(io.BytesIO(z.read(f"arrays/{name}.npy")))
    array.flat[1] = value
    buf = io.BytesIO()
    np.save(buf, array)
    err = _refused(_with_array(archive, tmp_path / "bad.zip", name, buf.getvalue()),
                   "expected finite numbers, found one at index")
    assert err.field == f"/arrays/{name}" and str(err.value) == str(value)


@pytest.mark.parametrize("edit, words", [
    (lambda t: t.replace('"kind": ', '"kind": "gmm", "kind": ', 1), ["key 'kind' appears twice"]),
    (lambda t: t.replace('"meta": {', '"meta": {"x": ' + "[" * 5000 + "]" * 5000 + ", ", 1),
     ["nested more than 64 deep"]),
    (lambda t: t.replace('"kind": ', '"x": ' + "9" * 5000 + ', "kind": ', 1),
     ["/x", "at most 32 digits"]),
])
def test_hostile_manifest_json_is_refused_in_one_line(tmp_path, archive, edit, words):
    with zipfile.ZipFile(archive) as z:
        text = edit(z.read("manifest.json").decode())
    err = _refused(_rewrite(archive, tmp_path / "m.zip", members={"manifest.json": text.encode()}),
                   "manifest.json", *words)
    assert "\n" not in str(err)


def test_archives_and_members_past_the_size_limit_are_refused_unread(tmp_path, archive,
                                                                    monkeypatch):
    from skillcell.models import storage
    bomb = tmp_path / "bomb.zip"   # a member that inflates to a thousand times its size
    with zipfile.ZipFile(archive) as z, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as out:
        for name in z.namelist():
            out.writestr(name, bytes(2 ** 22) if name == "arrays/means.npy" else z.read(name))
    monkeypatch.setattr(storage, "MAX_BYTES", bomb.stat().st_size - 1)
    _refused(bomb, f"model archive is larger than {bomb.stat().st_size - 1} bytes")
    monkeypatch.setattr(storage, "MAX_BYTES", 2 ** 20)
    _refused(bomb, f"member arrays/means.npy claims {2 ** 22} bytes, more than {2 ** 20}")


@pytest.mark.parametrize("meta", [{"x": float("nan")}, {"seed": np.int64(3)}])
def test_meta_that_would_not_load_is_not_written(archive, tphsmm, meta):
    before = archive.read_bytes()
    with pytest.raises(SkillcellError) as info:
        save_model(archive, tphsmm, meta=meta)
    assert info.value.field == "/meta"
    assert archive.read_bytes() == before


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_corruption_is_refused_with_a_skillcell_error(tmp_path, archive, data):
    """Random cuts and byte flips: the load fails with SkillcellError, or the bytes it needs are
    intact and it loads the same model; never another exception."""
    blob = bytearray(archive.read_bytes())
    if data.draw(st.booleans(), label="truncate"):
        blob = blob[:data.draw(st.integers(0, len(blob) - 1), label="length")]
    for _ in range(data.draw(st.integers(1, 8), label="flips")):
        if blob:
            i = data.draw(st.integers(0, len(blob) - 1), label="at")
            blob[i] ^= data.draw(st.integers(1, 255), label="xor")
    bad = tmp_path / "fuzzed.zip"
    bad.write_bytes(bytes(blob))
    try:
        loaded = load_model(bad)
    except SkillcellError:
        return
    for a, b in zip(_arrays(load_model(archive)), _arrays(loaded), strict=True):
        assert np.array_equal(a, b)
