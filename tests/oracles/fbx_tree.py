"""The node tree of a binary FBX file (7.x), read and written back byte for byte:
what the FBX fuzz cases (bench/fuzz.py, tests/unit/test_fuzz.py) mutate.

A file is its 27-byte header, its top-level nodes and what follows their null
record (the footer), kept as bytes.
A :class:`Node` is a name, its properties (each ``(type code, value)``:
``Y C I F D L`` scalars, ``f d l i b`` numpy arrays, ``S R`` bytes) and its
children.  Arrays are written uncompressed unless the node read had them
zlib-compressed (``Node.packed``); offsets are 32-bit before version 7500,
64-bit from it (the format as ufbx and Blender's exporter write it).
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

MAGIC = b"Kaydara FBX Binary  \x00\x1a\x00"
_SCALARS = {b"Y": "<h", b"C": "<?", b"I": "<i", b"F": "<f", b"D": "<d", b"L": "<q"}
_ARRAYS = {b"f": "<f4", b"d": "<f8", b"l": "<i8", b"i": "<i4", b"b": "<?"}


@dataclass
class Node:
    name: bytes
    props: list[tuple[bytes, object]] = field(default_factory=list)
    children: list["Node"] = field(default_factory=list)
    packed: bool = False  #: its arrays were zlib-compressed

    def walk(self):
        """This node and every node below it, depth first."""
        yield self
        for c in self.children:
            yield from c.walk()


@dataclass
class FBXFile:
    version: int
    nodes: list[Node]
    footer: bytes

    def walk(self):
        for n in self.nodes:
            yield from n.walk()


def read(data: bytes) -> FBXFile:
    if not data.startswith(MAGIC):
        raise ValueError("not a binary FBX file")
    version = struct.unpack_from("<I", data, 23)[0]
    wide = version >= 7500
    pos, nodes = 27, []
    while True:
        node, pos = _node(data, pos, wide)
        if node is None:
            break
        nodes.append(node)
    return FBXFile(version, nodes, data[pos:])


def _node(data: bytes, pos: int, wide: bool) -> tuple[Node | None, int]:
    fmt = "<QQQ" if wide else "<III"
    end, n_props, _ = struct.unpack_from(fmt, data, pos)
    pos += struct.calcsize(fmt)
    name_len = data[pos]
    pos += 1
    if end == 0:
        return None, pos
    node = Node(data[pos:pos + name_len])
    pos += name_len
    for _ in range(n_props):
        code = data[pos:pos + 1]
        pos += 1
        if code in _SCALARS:
            f = _SCALARS[code]
            node.props.append((code, struct.unpack_from(f, data, pos)[0]))
            pos += struct.calcsize(f)
        elif code in _ARRAYS:
            count, encoding, size = struct.unpack_from("<III", data, pos)
            pos += 12
            raw = data[pos:pos + size]
            pos += size
            if encoding == 1:
                raw, node.packed = zlib.decompress(raw), True
            node.props.append((code, np.frombuffer(raw, _ARRAYS[code], count).copy()))
        elif code in (b"S", b"R"):
            size = struct.unpack_from("<I", data, pos)[0]
            node.props.append((code, data[pos + 4:pos + 4 + size]))
            pos += 4 + size
        else:
            raise ValueError(f"property type {code!r} at byte {pos - 1}")
    while pos < end:
        child, pos = _node(data, pos, wide)
        if child is None:
            break
        node.children.append(child)
    return node, end


def write(f: FBXFile) -> bytes:
    wide = f.version >= 7500
    out = bytearray(MAGIC + struct.pack("<I", f.version))
    for n in f.nodes:
        _write_node(out, n, wide)
    return bytes(out + _null(wide) + f.footer)


def _null(wide: bool) -> bytes:
    return b"\0" * (25 if wide else 13)


def _write_node(out: bytearray, n: Node, wide: bool) -> None:
    props = bytearray()
    for code, value in n.props:
        props += code
        if code in _SCALARS:
            props += struct.pack(_SCALARS[code], value)
        elif code in _ARRAYS:
            raw = np.ascontiguousarray(value, _ARRAYS[code]).tobytes()
            body = zlib.compress(raw) if n.packed else raw
            props += struct.pack("<III", len(value), int(n.packed), len(body)) + body
        else:
            props += struct.pack("<I", len(value)) + value
    fmt = "<QQQ" if wide else "<III"
    start = len(out)
    out += struct.pack(fmt, 0, len(n.props), len(props)) + bytes([len(n.name)]) + n.name + props
    for c in n.children:
        _write_node(out, c, wide)
    if n.children:
        out += _null(wide)
    struct.pack_into(fmt[:2], out, start, len(out))
