"""Saving and loading models: the skillcell model archive, format version 1.

An archive is a zip file with

- ``manifest.json``: what the archive holds, checked against ``schemas/model-archive.schema.json``
  (format name and version, model kind, state layout, and for every array its shape, dtype and
  SHA-256 of its ``.npy`` bytes), plus free-form provenance under ``meta``;
- ``arrays/<name>.npy``: one NumPy array per model parameter, written bit-exactly.

:func:`load_model` refuses a file that is missing, not a zip (or truncated), lacks or breaks its
manifest, is of another format version, or whose arrays are missing, of the wrong shape or dtype,
altered (checksum), or describe no valid model; the :class:`~skillcell.errors.SkillcellError`
names the file, the field and the value. :func:`save_model` writes to a temporary file and
renames it, so an existing archive is never left half-written.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import secrets
import tokenize
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from skillcell import __version__
from skillcell.errors import SkillcellError
from skillcell.models.frames import Layout
from skillcell.models.gmm import GMM
from skillcell.models.hsmm import TPHSMM, SemiMarkovChain
from skillcell.models.tpgmm import TPGMM
from skillcell.parsing import MAX_BYTES, parse_json
from skillcell.schema import validate

FORMAT = "skillcell-model-archive"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"

Model = GMM | TPGMM | TPHSMM


def _encode(model: Model) -> tuple[str, Layout, dict[str, np.ndarray], dict[str, float]]:
    if isinstance(model, GMM):
        return "gmm", model.layout, _mixture_arrays(model), {}
    if isinstance(model, TPGMM):
        return "tpgmm", model.layout, _mixture_arrays(model), {}
    if isinstance(model, TPHSMM):
        c = model.chain
        arrays = _mixture_arrays(model.tpgmm) | {
            "log_initial": c.log_initial, "log_transition": c.log_transition,
            "log_exit": c.log_exit, "duration_mean": c.duration_mean,
            "duration_std": c.duration_std}
        return "tphsmm", model.layout, arrays, {"max_duration": c.max_duration}
    raise TypeError(f"cannot save a {type(model).__name__}")


def _mixture_arrays(m: GMM | TPGMM) -> dict[str, np.ndarray]:
    return {"weights": m.weights, "means": m.means, "covariances": m.covariances}


_ARRAYS = {
    "gmm": ("weights", "means", "covariances"),
    "tpgmm": ("weights", "means", "covariances"),
    "tphsmm": ("weights", "means", "covariances", "log_initial", "log_transition", "log_exit",
               "duration_mean", "duration_std"),
}
_SCALARS = {"gmm": (), "tpgmm": (), "tphsmm": ("max_duration",)}


def _decode(kind: str, layout: Layout, a: dict[str, np.ndarray], s: dict[str, float]) -> Model:
    if kind == "gmm":
        return GMM(a["weights"], a["means"], covariances=a["covariances"], layout=layout)
    tpgmm = TPGMM(a["weights"], a["means"], a["covariances"], layout)
    if kind == "tpgmm":
        return tpgmm
    chain = SemiMarkovChain(a["log_initial"], a["log_transition"], a["log_exit"],
                            a["duration_mean"], a["duration_std"], int(s["max_duration"]))
    return TPHSMM(tpgmm, chain)


def _npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def save_model(path: str | Path, model: Model, *, meta: dict[str, Any] | None = None) -> Path:
    """Write ``model`` to the archive ``path`` (atomically); ``meta`` is JSON provenance."""
    path = Path(path)
    kind, layout, arrays, scalars = _encode(model)
    manifest: dict[str, Any] = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "kind": kind,
        "skillcell_version": __version__, "layout": layout.to_dict(), "arrays": {},
        "scalars": scalars, "meta": meta or {},
    }
    blobs = {}
    for name, array in arrays.items():
        array = np.asarray(array)
        blob = _npy_bytes(array)
        blobs[name] = blob
        manifest["arrays"][name] = {"shape": list(array.shape), "dtype": str(array.dtype),
                                    "sha256": hashlib.sha256(blob).hexdigest()}
    try:  # what load_model would refuse is never written
        text = json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise SkillcellError(f"meta must be plain JSON (no NaN, no NumPy values): {e}",
                             path=path, field="/meta") from None
    validate(manifest, "model-archive", path=path, what=f"{MANIFEST} to write:")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{secrets.token_hex(8)}.tmp"
    # created like any new file (mode 0666 less the umask), unlike mkstemp's 0600
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            with zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as z:   # members dated 1980: the same
                z.writestr(_member_info(MANIFEST), text)                 # model, the same bytes
                for name, blob in blobs.items():
                    z.writestr(_member_info(f"arrays/{name}.npy"), blob)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # the rename itself survives a power cut
    finally:
        os.close(dir_fd)
    return path


def read_manifest(path: str | Path) -> dict[str, Any]:
    """The validated manifest of an archive (without loading its arrays)."""
    with _open(Path(path)) as z:
        return _manifest(Path(path), z)


def load_model(path: str | Path, *, kind: str | None = None) -> Model:
    """Read a model archive; ``kind`` (``"gmm"``, ``"tpgmm"``, ``"tphsmm"``) demands a model kind."""
    path = Path(path)
    with _open(path) as z:
        manifest = _manifest(path, z)
        if kind is not None and manifest["kind"] != kind:
            raise SkillcellError(f"expected a {kind} model", path=path, field="/kind",
                                 value=manifest["kind"])
        k = manifest["kind"]
        for name in _ARRAYS[k]:
            if name not in manifest["arrays"]:
                raise SkillcellError(f"a {k} archive needs array {name!r}", path=path,
                                     field="/arrays")
        for name in _SCALARS[k]:
            if name not in manifest["scalars"]:
                raise SkillcellError(f"a {k} archive needs scalar {name!r}", path=path,
                                     field="/scalars")
        arrays = {name: _array(path, z, name, manifest["arrays"][name]) for name in _ARRAYS[k]}
    try:
        layout = Layout.from_dict(manifest["layout"])
    except ValueError as e:
        raise SkillcellError(f"invalid state layout: {e}", path=path, field="/layout",
                             value=manifest["layout"]) from None
    try:
        return _decode(k, layout, arrays, manifest["scalars"])
    except ValueError as e:
        raise SkillcellError(f"the arrays describe no valid {k} model: {e}", path=path) from None


def _member_info(name: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    return info


def _open(path: Path) -> zipfile.ZipFile:
    if not path.is_file():
        raise SkillcellError("no such model archive", path=path)
    if path.stat().st_size > MAX_BYTES:
        raise SkillcellError(f"model archive is larger than {MAX_BYTES} bytes", path=path)
    try:
        return zipfile.ZipFile(path)
    except (zipfile.BadZipFile, NotImplementedError, OSError, ValueError, EOFError):
        raise SkillcellError("not a skillcell model archive: not a zip file, or truncated",
                             path=path) from None


def _member(path: Path, z: zipfile.ZipFile, name: str) -> bytes:
    try:
        size = z.getinfo(name).file_size   # read stops there (a CRC error if the data go on)
    except KeyError:
        raise SkillcellError(f"archive has no {name}", path=path) from None
    if size > MAX_BYTES:
        raise SkillcellError(f"archive member {name} claims {size} bytes, more than {MAX_BYTES}",
                             path=path)
    try:
        return z.read(name)
    except (zipfile.BadZipFile, zlib.error, NotImplementedError, EOFError, OSError,
            ValueError) as e:  # CRC, inflate, unsupported compression
        raise SkillcellError(f"archive member {name} is corrupt ({e})", path=path) from None


def _manifest(path: Path, z: zipfile.ZipFile) -> dict[str, Any]:
    manifest = parse_json(_member(path, z, MANIFEST), path, MANIFEST)
    if isinstance(manifest, dict):
        if manifest.get("format") not in (None, FORMAT):
            raise SkillcellError(f"not a skillcell model archive (format should be {FORMAT!r})",
                                 path=path, field="/format", value=manifest.get("format"))
        version = manifest.get("format_version")
        if isinstance(version, int | float) and not isinstance(version, bool) \
                and (type(version) is not int or version != FORMAT_VERSION):
            raise SkillcellError(
                f"format version {version} is not supported: this skillcell "
                f"{__version__} reads version {FORMAT_VERSION}", path=path,
                field="/format_version", value=version)
    validate(manifest, "model-archive", path=path, what=f"{MANIFEST} does not match its schema:")
    return manifest


def _array(path: Path, z: zipfile.ZipFile, name: str, spec: dict[str, Any]) -> np.ndarray:
    field = f"/arrays/{name}"
    blob = _member(path, z, f"arrays/{name}.npy")
    if hashlib.sha256(blob).hexdigest() != spec["sha256"]:
        raise SkillcellError("array data do not match their checksum (file altered or corrupt)",
                             path=path, field=f"{field}/sha256")
    array = _npy(path, blob, field)
    if list(array.shape) != spec["shape"]:
        raise SkillcellError(f"array shape differs from the manifest {spec['shape']}",
                             path=path, field=f"{field}/shape", value=list(array.shape))
    if str(array.dtype) != spec["dtype"]:
        raise SkillcellError(f"array dtype differs from the manifest {spec['dtype']!r}",
                             path=path, field=f"{field}/dtype", value=str(array.dtype))
    if array.dtype.kind == "f":
        # log-probabilities may be -inf (a start, transition or exit that cannot happen)
        bad = np.isnan(array) | (array == np.inf if name.startswith("log_") else np.isinf(array))
        if bad.any():
            at = [int(i) for i in np.unravel_index(np.argmax(bad), array.shape)]
            raise SkillcellError(f"expected finite numbers, found one at index {at}",
                                 path=path, field=field, value=float(array[tuple(at)]))
    return array


def _npy(path: Path, blob: bytes, field: str) -> np.ndarray:
    """The array in the .npy bytes ``blob``, refused unless its header describes exactly the data
    that follow (NumPy allocates what a header claims, 1e11 elements too, before reading)."""
    stream = io.BytesIO(blob)
    try:
        version = np.lib.format.read_magic(stream)
        if version not in ((1, 0), (2, 0)):
            raise ValueError(f"unsupported .npy format version {version}")
        header = {(1, 0): np.lib.format.read_array_header_1_0,
                  (2, 0): np.lib.format.read_array_header_2_0}[version]
        shape, _, dtype = header(stream)
        size = math.prod(shape) * dtype.itemsize
        if size != len(blob) - stream.tell():
            raise ValueError(f"its header claims shape {shape} of {dtype} ({size} bytes), "
                             f"the data are {len(blob) - stream.tell()} bytes")
        return np.lib.format.read_array(io.BytesIO(blob), allow_pickle=False)
    # NumPy tokenises the header (a dict literal) itself before evaluating it
    except (ValueError, EOFError, SyntaxError, tokenize.TokenError) as e:
        raise SkillcellError(f"array is unreadable ({e})", path=path, field=field) from None
