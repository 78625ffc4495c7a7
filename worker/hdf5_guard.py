"""Untrusted HDF5: what an uploaded file may contain, and member access that cannot be led outside it.

Robomimic data needs none of HDF5's ways of pointing elsewhere (soft and external links, raw data stored in
another file, virtual datasets), nor exotic types (references, compounds, opaque, vlen arrays), so a file that
has any of them is refused whole by `scan_file`, which walks the file once through hard links only, never
reading array data. Readers still open every member through `member`, which follows hard links only and
checks every dataset's storage, so a file that slipped past the scan could not make them follow a link or read
another file either.

One rule for every caller of h5py here: never hand a lazy h5py view (`.keys()`, `.items()`) to code that may raise
while iterating. h5py holds its global lock while such an iterator is suspended, so an exception thrown there
leaves the lock held by a dead frame and every later HDF5 call in the process waits forever. `member_names`
materialises a group's names first.
"""

from __future__ import annotations

import math
import unicodedata
from dataclasses import dataclass

import h5py
import numpy as np
from h5py import h5d, h5l, h5o

__all__ = [
    "DemoFileError",
    "FileLimits",
    "member",
    "member_names",
    "scan_file",
]

_LINK_KINDS = {h5l.TYPE_SOFT: "a soft link", h5l.TYPE_EXTERNAL: "an external link"}
_NUMERIC_KINDS = "biuf"
# Compression and checksum filters that ship inside HDF5 and h5py (gzip, shuffle, fletcher32, szip, nbit,
# scaleoffset, lzf). Anything else would need a plugin loaded from disk to be read at all.
_KNOWN_FILTERS = {1, 2, 3, 4, 5, 6, 32000}
MAX_NAME = 255
"""Longest member name (characters): filter keys and obs keys are stored in SQL columns of this width."""


class DemoFileError(ValueError):
    """The file is not a usable robomimic demo file; str(e) names the problem (and the demo/key)."""


@dataclass(frozen=True)
class FileLimits:
    """Declared sizes a file may have, checked from its metadata before any array is read.

    A 4 MB upload can declare terabytes of compressed zeros; these bounds are what any later read, training
    included, may cost. The server takes them from its settings (`DISCERN_MAX_*`).
    """

    max_array_bytes: int = 4 * 1024**3
    """Uncompressed bytes of one dataset."""
    max_chunk_bytes: int = 64 * 1024**2
    """Uncompressed bytes of one chunk: reading a single value decompresses its whole chunk."""
    max_demos: int = 50_000
    max_objects: int = 2_000_000
    """Groups and datasets in the whole file, which bounds the time `scan_file` itself may take."""
    max_steps: int = 2**31 - 1
    """Time steps of one demo (the SQL column is a 32-bit integer)."""
    max_attribute_bytes: int = 16 * 1024**2
    """Stored bytes of one attribute (env_args, a demo's model XML)."""


def _decoded(name: bytes | str, parent: str) -> str:
    """A member name as text: valid UTF-8, no control characters, at most MAX_NAME characters a part.

    `name` is relative to `parent` (a path for messages, "" for the file's root) and may have several parts."""
    shown = name.decode("utf-8", "backslashreplace") if isinstance(name, bytes) else name
    place = f"{parent}/{shown}" if parent else shown
    if isinstance(name, bytes):
        try:
            name = name.decode("utf-8")
        except UnicodeDecodeError:
            raise DemoFileError(f"{place}: the name is not valid UTF-8") from None
    last = name.rsplit("/", 1)[-1]
    if len(last) > MAX_NAME:
        raise DemoFileError(f"{place[:80]}...: a name of {len(last)} characters; at most {MAX_NAME} are allowed")
    if any(unicodedata.category(ch) == "Cc" for ch in last):
        raise DemoFileError(f"{place!r}: the name contains a control character")
    return name


def member_names(group: h5py.Group, where: str) -> list[str]:
    """The names in a group, read to the end before anything is checked (see the module docstring)."""
    names = list(group.keys())
    return [_decoded(name, where) for name in names]


def _place(where: str, name: str) -> str:
    return name if where == "the file" else f"{where}/{name}"


def member(group: h5py.Group, name: str, where: str) -> h5py.Group | h5py.Dataset | None:
    """The group or dataset `name` directly inside `group`, or None; never follows a soft or external link.

    `name` may come from a request (an obs key), so a path with '/' is refused: its middle parts could be links.
    """
    if not name or "/" in name or name in (".", ".."):
        raise DemoFileError(f"invalid member name {name!r} in {where}: must be a non-empty name without '/'")
    try:
        encoded = name.encode("utf-8")
    except UnicodeEncodeError:
        raise DemoFileError(f"invalid member name {name!r} in {where}: not valid UTF-8") from None
    links = group.id.links
    if not links.exists(encoded):  # H5Lexists on one name: it resolves no link
        return None
    kind = links.get_info(encoded, lapl=group._lapl).type
    if kind != h5l.TYPE_HARD:
        what = _LINK_KINDS.get(kind, "a user-defined link")
        raise DemoFileError(f"{_place(where, name)} is {what}; links are refused")
    obj = group[name]
    if isinstance(obj, h5py.Dataset):
        _check_storage(obj.id, _place(where, name))
    elif not isinstance(obj, h5py.Group):
        raise DemoFileError(f"{_place(where, name)} is a named datatype, not a group or dataset")
    return obj


def _check_storage(dataset_id: h5d.DatasetID, where: str) -> None:
    plist = dataset_id.get_create_plist()
    if plist.get_layout() == h5d.VIRTUAL:
        raise DemoFileError(f"{where} is a virtual dataset (its data lives in other files); refused")
    if plist.get_external_count() > 0:
        raise DemoFileError(f"{where} stores its data in an external file; refused")


def _dtype_problem(dtype: np.dtype, *, strings: bool) -> str | None:
    """Why a stored type is refused, or None. Numbers always pass, strings where `strings`."""
    if dtype.kind in _NUMERIC_KINDS and dtype.fields is None and dtype.subdtype is None:
        return None
    if h5py.check_string_dtype(dtype) is not None:
        return None if strings else "strings"
    if h5py.check_ref_dtype(dtype) is not None:
        return "object references"
    if h5py.check_vlen_dtype(dtype) is not None:
        return "variable-length sequences"
    if dtype.fields is not None:
        return "a compound type"
    if dtype.kind == "c":
        return "complex numbers"
    if dtype.kind == "V":
        return "opaque or array-typed values"
    return f"values of type {dtype}"


def _check_dataset(dataset_id: h5d.DatasetID, where: str, limits: FileLimits | None) -> None:
    _check_storage(dataset_id, where)
    dtype = dataset_id.dtype
    in_mask = where.startswith("mask/")
    problem = _dtype_problem(dtype, strings=in_mask or not where.startswith("data/"))
    if problem:
        expected = "strings (demo names)" if in_mask else "numbers"
        raise DemoFileError(f"{where} holds {problem}; expected {expected}")
    shape = dataset_id.shape
    if shape is None:  # a null dataspace holds no values at all
        raise DemoFileError(f"{where} has no dataspace (a null dataset)")
    plist = dataset_id.get_create_plist()
    for index in range(plist.get_nfilters()):
        code = plist.get_filter(index)[0]
        if code not in _KNOWN_FILTERS:
            raise DemoFileError(f"{where} is compressed with HDF5 filter {code}, which needs a plugin; "
                                "use gzip, lzf or szip")
    if limits is None:
        return
    itemsize = dtype.itemsize
    declared = math.prod(shape) * itemsize
    if declared > limits.max_array_bytes:
        raise DemoFileError(f"{where} declares {declared} bytes (shape {tuple(shape)}, {dtype}), more than the "
                            f"limit of {limits.max_array_bytes} bytes per dataset (DISCERN_MAX_ARRAY_BYTES)")
    if plist.get_layout() == h5d.CHUNKED:
        chunk = math.prod(plist.get_chunk()) * itemsize
        if chunk > limits.max_chunk_bytes:
            raise DemoFileError(f"{where} has chunks of {chunk} bytes, more than the limit of "
                                f"{limits.max_chunk_bytes} bytes (DISCERN_MAX_CHUNK_BYTES)")


def _check_attributes(obj: h5py.Group | h5py.Dataset, where: str, limits: FileLimits | None) -> None:
    attrs = obj.attrs
    for name in list(attrs.keys()):
        place = f"{where} attr {_decoded(name, where + ' attr')}"
        attr_id = attrs.get_id(name)
        problem = _dtype_problem(attr_id.dtype, strings=True)
        if problem:
            raise DemoFileError(f"{place} holds {problem}; expected numbers or strings")
        if limits is None:
            continue
        stored = attr_id.get_storage_size()
        string = h5py.check_string_dtype(attr_id.dtype)
        if string is not None and string.length is None:
            # Variable-length strings live in the file's heap, uncompressed: reading one costs at most bytes the
            # upload itself holds, and only the read tells its length.
            stored = sum(len(v) for v in np.ravel(np.asarray(attrs[name], dtype=object))
                         if isinstance(v, (str, bytes)))
        if stored > limits.max_attribute_bytes:
            raise DemoFileError(f"{place} stores {stored} bytes, more than the limit of "
                                f"{limits.max_attribute_bytes} bytes (DISCERN_MAX_ATTRIBUTE_BYTES)")


def scan_file(node: h5py.File | h5py.Group, limits: FileLimits | None) -> None:
    """Refuse a file (or one group of it) with links, storage outside the file, exotic types or declared sizes
    past `limits`.

    Walks every link once (through hard links only, so a link cycle cannot loop), then every object once.
    Reads metadata only; raises DemoFileError naming the first problem. `limits` None checks everything but
    sizes (a copy of a file that passed with the server's limits, which may be larger than the defaults).
    """
    most = limits.max_objects if limits is not None else None
    prefix = "" if node.name == "/" else node.name.lstrip("/") + "/"
    links: list[tuple[bytes, int]] = []

    def on_link(name: bytes, info: h5l.LinkInfo) -> bool | None:
        links.append((name, info.type))
        return True if most is not None and len(links) > most else None  # a non-None result stops the walk

    node.id.links.visit(on_link, info=True)
    if most is not None and len(links) > most:
        raise DemoFileError(f"the file has more than {most} members, the limit "
                            "(DISCERN_MAX_OBJECTS)")
    for name, kind in links:
        where = prefix + _decoded(name, prefix.rstrip("/"))
        if kind != h5l.TYPE_HARD:
            what = _LINK_KINDS.get(kind, "a user-defined link")
            raise DemoFileError(f"{where} is {what}; robomimic files need no links, so they are refused")

    objects: list[tuple[bytes, int, int]] = []
    h5o.visit(node.id, lambda name, info: objects.append((name, info.type, info.num_attrs)), info=True)
    _check_attributes(node, prefix.rstrip("/") or "the file", limits)
    for raw, kind, num_attrs in objects:
        name = raw.decode("utf-8")  # every name passed _decoded above
        where = prefix + name
        if kind == h5o.TYPE_NAMED_DATATYPE:
            raise DemoFileError(f"{where} is a named datatype; robomimic files have none")
        if kind == h5o.TYPE_DATASET:
            _check_dataset(h5d.open(node.id, raw), where, limits)
        if num_attrs:
            _check_attributes(node[name], where, limits)
