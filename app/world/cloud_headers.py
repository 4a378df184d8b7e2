"""Checking a PCD, PLY or XYZ file against its own header before trusting what Open3D read from it.

Open3D reads a PLY shorter than its header, a PLY with a bad token mid-file or an ASCII PCD cut in half
"fine": it prints a warning (or nothing) and fills the missing points from leftover memory. A cloud is
only used when the file holds every point its header announces, in the layout the header declares.
"""

from __future__ import annotations

import struct
from pathlib import Path

from app.exceptions import CloudError

_PLY_SIZES = {
    "char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
    "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8,
}  # fmt: skip
_MAX_HEADER_BYTES = 64 * 1024


def _header_lines(path: Path, data: bytes, end_marker: bytes | None) -> tuple[list[str], int]:
    """The header's lines and the offset of the first data byte."""
    if end_marker is not None:  # PLY: everything up to "end_header\n"
        at = data.find(end_marker, 0, _MAX_HEADER_BYTES)
        if at < 0:
            raise CloudError(f"{path}: no 'end_header' line: not a whole PLY file")
        nl = data.find(b"\n", at)
        body = nl + 1 if nl >= 0 else len(data)
        return data[:at].decode("ascii", "replace").splitlines(), body
    lines, pos = [], 0  # PCD: every line up to and including DATA
    while pos < min(len(data), _MAX_HEADER_BYTES):
        nl = data.find(b"\n", pos)
        line = data[pos : len(data) if nl < 0 else nl].decode("ascii", "replace").strip()
        pos = len(data) if nl < 0 else nl + 1
        lines.append(line)
        if line.upper().startswith("DATA"):
            return lines, pos
    raise CloudError(f"{path}: no 'DATA' line in the first {_MAX_HEADER_BYTES // 1024} KB: not a whole PCD file")


def _int(path: Path, text: str, what: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise CloudError(f"{path}: header {what} {text!r} is not a whole number") from None
    if n < 0:
        raise CloudError(f"{path}: header {what} {n} is negative")
    return n


def _check_ascii_rows(
    path: Path, body: bytes, n_rows: int, n_tokens: int, *, skip_rows: int = 0, last: bool = True
) -> None:
    """``n_rows`` lines of ``n_tokens`` numbers each after ``skip_rows`` lines (ASCII PCD and PLY).

    With ``last`` (nothing else follows these rows in the file) only blank lines may follow them.
    """
    rows = body.split(b"\n")
    if last and any(r.strip() for r in rows[skip_rows + n_rows :]):
        extra = sum(1 for r in rows[skip_rows + n_rows :] if r.strip())
        raise CloudError(
            f"{path}: {extra} line(s) follow the {n_rows} points the header announces (a corrupt count?):"
            " refusing a partial cloud"
        )
    for i in range(skip_rows, skip_rows + n_rows):
        if i >= len(rows) or (i == len(rows) - 1 and not rows[i].strip()):
            raise CloudError(
                f"{path}: the header announces {n_rows} points but the file holds {max(0, i - skip_rows)}"
                " (cut short?): refusing a partial cloud"
            )
        tokens = rows[i].split()
        if len(tokens) != n_tokens:
            raise CloudError(
                f"{path}: point {i - skip_rows + 1} has {len(tokens)} values where the header declares {n_tokens}"
                " (cut short or corrupt): refusing a partial cloud"
            )
        try:
            [float(t) for t in tokens]
        except ValueError:
            raise CloudError(
                f"{path}: point {i - skip_rows + 1} holds a value that is not a number: {rows[i][:80]!r}"
            ) from None
        if i == len(rows) - 1:  # the last point's line has no newline: its last number may be cut
            raise CloudError(
                f"{path}: the file ends inside point {i - skip_rows + 1}'s line (cut short?); if the file is whole,"
                " end it with a newline"
            )


def expected_ply_points(path: Path, data: bytes) -> int:
    """The vertex count a PLY header announces, after checking the file holds them all.

    Raises:
        CloudError: No vertex element, a malformed header, or fewer (or unparsable) vertices than announced.
    """
    lines, body = _header_lines(path, data, b"end_header")
    fmt, elements = None, []  # [name, count, [property sizes or None for a list]]
    for line in lines[1:]:
        t = line.split()
        if not t or t[0] in ("comment", "obj_info"):
            continue
        if t[0] == "format" and len(t) >= 2:
            fmt = t[1]
        elif t[0] == "element" and len(t) == 3:
            elements.append([t[1], _int(path, t[2], f"'element {t[1]}' count"), []])
        elif t[0] == "property" and elements:
            elements[-1][2].append(None if t[1] == "list" else _PLY_SIZES.get(t[1], -1))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise CloudError(f"{path}: PLY format {fmt!r} is not ascii, binary_little_endian or binary_big_endian")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise CloudError(f"{path}: the PLY header declares no 'element vertex'")
    iv = names.index("vertex")
    n, props = elements[iv][1], elements[iv][2]
    if any(p == -1 for p in props):
        raise CloudError(f"{path}: the PLY vertex element has a property of an unknown type")
    before = elements[:iv]
    if fmt == "ascii":
        _check_ascii_rows(
            path, data[body:], n, len(props), skip_rows=sum(e[1] for e in before), last=iv == len(elements) - 1
        )
    elif None not in props and all(None not in e[2] for e in before):
        start = body + sum(e[1] * sum(e[2]) for e in before)
        need = start + n * sum(props)
        if len(data) < need:
            held = max(0, (len(data) - start) // max(sum(props), 1))
            raise CloudError(
                f"{path}: the header announces {n} vertices but the file holds {held}"
                f" ({len(data)} of {need} bytes; cut short?): refusing a partial cloud"
            )
        if iv == len(elements) - 1 and len(data) != need:
            raise CloudError(
                f"{path}: {len(data) - need} bytes follow the {n} vertices the header announces"
                " (a corrupt count?): refusing a partial cloud"
            )
    return n


def expected_pcd_points(path: Path, data: bytes) -> int:
    """The point count a PCD header announces, after checking the file holds them all.

    Raises:
        CloudError: A malformed header, or fewer (or unparsable) points than announced.
    """
    lines, body = _header_lines(path, data, None)
    head: dict[str, list[str]] = {}
    for line in lines:
        t = line.split()
        if t and not t[0].startswith("#"):
            head[t[0].upper()] = t[1:]
    try:
        fields = head["FIELDS"]
        sizes = [_int(path, s, "SIZE") for s in head["SIZE"]]
        counts = [_int(path, c, "COUNT") for c in head.get("COUNT", ["1"] * len(fields))]
        data_kind = head["DATA"][0].lower()
    except (KeyError, IndexError):
        raise CloudError(f"{path}: the PCD header lacks FIELDS, SIZE or DATA") from None
    if not (len(fields) == len(sizes) == len(counts)):
        raise CloudError(f"{path}: the PCD header's FIELDS, SIZE and COUNT have different lengths")
    wh = _int(path, (head.get("WIDTH") or ["0"])[0], "WIDTH") * _int(path, (head.get("HEIGHT") or ["1"])[0], "HEIGHT")
    n = _int(path, head["POINTS"][0] if head["POINTS"] else "", "POINTS") if "POINTS" in head else wh
    if "WIDTH" in head and n != wh:
        raise CloudError(f"{path}: the header's POINTS {n} differ from WIDTH × HEIGHT = {wh}: a corrupt header")
    stride = sum(s * c for s, c in zip(sizes, counts, strict=True))
    if data_kind == "ascii":
        _check_ascii_rows(path, data[body:], n, sum(counts))
    elif data_kind == "binary":
        if len(data) - body < n * stride:  # trailing padding is allowed (the count is checked against WIDTH)
            raise CloudError(
                f"{path}: the header announces {n} points but the file holds {(len(data) - body) / max(stride, 1):g}"
                f" ({len(data) - body} of {n * stride} bytes; cut short or a corrupt count?): refusing a partial cloud"
            )
    elif data_kind == "binary_compressed":
        if len(data) - body < 8:
            raise CloudError(f"{path}: a binary_compressed PCD cut short before its sizes: refusing a partial cloud")
        compressed, raw = struct.unpack("<II", data[body : body + 8])
        if raw != n * stride or len(data) - body - 8 < compressed:  # PCL pads the block
            raise CloudError(
                f"{path}: the compressed block ({compressed} bytes of {len(data) - body - 8} held, {raw} unpacked)"
                f" does not hold the {n} points of {stride} bytes the header announces: refusing a partial cloud"
            )
    else:
        raise CloudError(f"{path}: PCD DATA {data_kind!r} is not ascii, binary or binary_compressed")
    return n


def check_xyz_rows(path: Path, data: bytes) -> int:
    """The rows of an XYZ file (no header: each non-empty line starts with three numbers).

    Raises:
        CloudError: A line that does not hold three numbers (a file cut mid-line, or a bad token).
    """
    n = 0
    for i, row in enumerate(data.split(b"\n")):
        tokens = row.split()
        if not tokens:
            continue
        try:
            if len(tokens) < 3:
                raise ValueError
            [float(t) for t in tokens[:3]]
        except ValueError:
            raise CloudError(f"{path}: line {i + 1} is not three numbers x y z: {row[:80]!r}") from None
        n += 1
    return n
