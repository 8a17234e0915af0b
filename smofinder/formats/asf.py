"""Reader for Acclaim Skeleton Files (ASF).

An ASF file describes one performer's skeleton: units, the root, one block
per bone (``direction``, ``length``, ``axis``, optional ``dof`` and
``limits``) and the hierarchy.  :func:`read_asf` returns a :class:`Skeleton`.

The reader takes LF, CRLF and CR line ends (mixed in one file too), ``#``
comments and bytes that are not UTF-8 (the file is decoded as Latin-1, so
every byte is a character).  Problems raise :class:`FormatError` naming file
and line.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from smofinder.core.constants import HIP_BONES
from smofinder.core.errors import FormatError
from smofinder.formats.textfile import number_text, shown, to_float

ROTATION_DOFS = ("rx", "ry", "rz")
TRANSLATION_DOFS = ("tx", "ty", "tz", "l")


@dataclass(frozen=True)
class Bone:
    """One ASF bone.

    ``direction`` is the bone's direction in the skeleton's rest pose
    ``(3,)``; ``length`` in ASF length units; ``axis`` the local frame's Euler
    angles ``(3,)`` in radians applied in ``axis_order`` (e.g. ``"XYZ"``);
    ``dof`` the channel names in the order the AMC lists their values.
    """

    name: str
    direction: np.ndarray
    length: float
    axis: np.ndarray
    axis_order: str
    dof: tuple[str, ...] = ()
    line: int = 0


@dataclass
class Skeleton:
    """An ASF skeleton.

    ``bones`` are in ASF ``:bonedata`` order; ``parent`` maps each bone name to
    its parent's name (``"root"`` for the root's children).  Root settings:
    ``root_order`` (AMC channel order, e.g. ``("tx", "ty", "tz", "rx", "ry",
    "rz")``), ``root_axis`` (Euler order of ``root_orientation``),
    ``root_position`` and ``root_orientation`` (radians), each ``(3,)``.
    ``angle_unit`` is ``"deg"`` or ``"rad"``, as in ``:units``.
    """

    path: str
    name: str
    angle_unit: str
    length_unit: float
    root_order: tuple[str, ...]
    root_axis: str
    root_position: np.ndarray
    root_orientation: np.ndarray
    bones: list[Bone]
    parent: dict[str, str]
    children: dict[str, list[str]] = field(default_factory=dict)

    @cached_property
    def bone_index(self) -> dict[str, int]:
        """Bone name -> position in ``bones``."""
        return {b.name: i for i, b in enumerate(self.bones)}

    @property
    def bone_names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bones)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the points of :func:`smofinder.positions`: the root, then
        the end point of every bone in ``:bonedata`` order."""
        return ("root",) + self.bone_names

    @property
    def joint_channels(self) -> tuple[tuple[str, tuple[str, ...]], ...]:
        """``(name, channels)`` of the root (its ``order`` line) and of every
        bone (its ``dof`` line), in joint order: what an AMC line of each holds."""
        return (("root", self.root_order),) + tuple((b.name, b.dof) for b in self.bones)

    @property
    def feature_bones(self) -> tuple[str, ...]:
        """Columns of the ``angles28`` feature: every bone except the hip joints."""
        return tuple(n for n in self.bone_names if n not in HIP_BONES)

    @cached_property
    def topological_order(self) -> list[int]:
        """Bone indices ordered so that every parent comes before its children."""
        order: list[int] = []
        stack = list(reversed(self.children.get("root", [])))
        while stack:
            name = stack.pop()
            order.append(self.bone_index[name])
            stack.extend(reversed(self.children.get(name, [])))
        return order

    @cached_property
    def chain_sizes(self) -> dict[str, int]:
        """Bone name -> number of bones on the longest path from it down to a
        leaf, itself included (SPEC §4)."""
        sizes: dict[str, int] = {}
        for i in reversed(self.topological_order):
            name = self.bones[i].name
            sizes[name] = 1 + max((sizes[c] for c in self.children.get(name, [])), default=0)
        return sizes

    def bone(self, name: str) -> Bone:
        return self.bones[self.bone_index[name]]

    @property
    def leg_length(self) -> float:
        """``length_lfemur + length_ltibia``: the unit of the ``posH93`` feature and of drawn figures."""
        return self.bone("lfemur").length + self.bone("ltibia").length


def _euler_order(tokens: list[str], path: str, line: int) -> str:
    order = "".join(tokens).upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise FormatError(path, line, f"bad axis order {' '.join(tokens)!r} (want a permutation of XYZ)")
    return order


def _floats(tokens: list[str], n: int, what: str, path: str, line: int) -> np.ndarray:
    if len(tokens) < n:
        raise FormatError(path, line, f"{what} needs {n} numbers, found {len(tokens)}")
    values = [to_float(t) for t in tokens[:n]]
    if None in values:
        raise FormatError(path, line, f"{what}: not a number in {shown(' '.join(tokens[:n]))}")
    if not all(map(math.isfinite, values)):
        raise FormatError(path, line, f"{what}: non-finite value in {shown(' '.join(tokens[:n]))}")
    return np.array(values)


def read_asf(path: str | Path) -> Skeleton:
    """Read an ASF file into a :class:`Skeleton`."""
    path = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise FormatError(path, None, f"cannot read skeleton: {e.strerror or e}") from None
    text = data.decode("latin-1")
    if not text.strip():
        raise FormatError(path, None, "empty file")

    # lines end at LF, CRLF or CR only (str.splitlines also ends them at \f, \x1c … \x85: not what an editor counts)
    lines = [(no, ln.decode("latin-1").split("#", 1)[0].split()) for no, ln in enumerate(data.splitlines(), 1)]
    lines = [(no, toks) for no, toks in lines if toks]
    name, angle_unit, length_unit, root, raw_bones, hierarchy = _sections(path, lines)
    scale = np.pi / 180.0 if angle_unit == "deg" else 1.0
    bones = [_bone(path, raw, scale) for raw in raw_bones]
    names = [b.name for b in bones]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise FormatError(path, bones[names.index(dup)].line, f"bone {dup!r} defined twice")
    root_order, root_axis, root_position, root_orientation = _root(path, root, scale)
    parent, children = _hierarchy(path, hierarchy, set(names) | {"root"})
    skeleton = Skeleton(
        path=path, name=name, angle_unit=angle_unit, length_unit=length_unit,
        root_order=root_order, root_axis=root_axis, root_position=root_position,
        root_orientation=root_orientation, bones=bones, parent=parent, children=children,
    )
    reached = set(skeleton.bones[i].name for i in skeleton.topological_order)
    missing = [n for n in names if n not in reached]
    if missing:
        bone = skeleton.bone(missing[0])
        raise FormatError(path, bone.line, f"bone {missing[0]!r} is not connected to the root in :hierarchy")
    return skeleton


def _sections(path: str, lines: list[tuple[int, list[str]]]) -> tuple:
    """``(name, angle unit, length unit, :root lines by keyword, raw bone blocks, :hierarchy
    lines)`` of an ASF file's non-empty lines (line number, tokens)."""
    angle_unit, length_unit, name = "deg", 1.0, Path(path).stem
    root: dict[str, tuple[int, list[str]]] = {}
    raw_bones: list[dict[str, tuple[int, list[str]]]] = []
    hierarchy: list[tuple[int, list[str]]] = []
    section, current = None, None
    last_key = None
    for no, toks in lines:
        head = toks[0]
        if head.startswith(":"):
            section = head.lower()
            if section == ":name" and len(toks) > 1:
                name = toks[1]
            if section == ":units" and len(toks) > 1:  # ":units mass 1 ..." on one line
                toks = toks[1:]
            else:
                continue
        if section == ":units":
            key = toks[0].lower()
            if key == "angle" and len(toks) > 1:
                unit = toks[1].lower()
                if unit.startswith("deg"):
                    angle_unit = "deg"
                elif unit.startswith("rad"):
                    angle_unit = "rad"
                else:
                    raise FormatError(path, no, f"unknown angle unit {toks[1]!r} (want deg or rad)")
            elif key == "length" and len(toks) > 1:
                length_unit = float(_floats(toks[1:], 1, "length unit", path, no)[0])
        elif section == ":root":
            root[toks[0].lower()] = (no, toks[1:])
        elif section == ":bonedata":
            key = toks[0].lower()
            if key == "begin":
                current = {"begin": (no, [])}
                last_key = None
            elif key == "end":
                if current is None:
                    raise FormatError(path, no, "'end' without 'begin' in :bonedata")
                raw_bones.append(current)
                current = None
            elif current is None:
                raise FormatError(path, no, f"{toks[0]!r} outside a begin/end bone block")
            elif key in ("id", "name", "direction", "length", "axis", "dof", "limits", "bodymass", "cofmass"):
                current[key] = (no, toks[1:])
                last_key = key
            elif last_key == "limits":
                pass  # continuation lines of 'limits'
            else:
                raise FormatError(path, no, f"unknown bone keyword {toks[0]!r}")
        elif section == ":hierarchy":
            if toks[0].lower() not in ("begin", "end"):
                hierarchy.append((no, toks))
    if current is not None:
        raise FormatError(path, current["begin"][0], "bone block has no 'end'")
    if not raw_bones:
        raise FormatError(path, None, "no :bonedata bones (is this an ASF file?)")
    return name, angle_unit, length_unit, root, raw_bones, hierarchy


def _bone(path: str, raw: dict[str, tuple[int, list[str]]], scale: float) -> Bone:
    """One ``begin``/``end`` block of ``:bonedata`` (keyword -> line, tokens) as a :class:`Bone`."""
    begin = raw["begin"][0]
    for key in ("name", "direction", "length", "axis"):
        if key not in raw:
            raise FormatError(path, begin, f"bone block has no {key!r}")
    bname = raw["name"][1][0] if raw["name"][1] else None
    if not bname:
        raise FormatError(path, raw["name"][0], "bone without a name")
    no, toks = raw["axis"]
    axis = _floats(toks, 3, "axis", path, no) * scale
    axis_order = _euler_order(toks[3:], path, no) if len(toks) > 3 else "XYZ"
    dof: tuple[str, ...] = ()
    if "dof" in raw:
        no, toks = raw["dof"]
        dof = tuple(t.lower() for t in toks)
        bad = [d for d in dof if d not in ROTATION_DOFS + TRANSLATION_DOFS]
        if bad:
            raise FormatError(path, no, f"unknown dof {bad[0]!r} of bone {bname!r}")
    direction = _floats(raw["direction"][1], 3, "direction", path, raw["direction"][0])
    length = float(_floats(raw["length"][1], 1, "length", path, raw["length"][0])[0])
    with np.errstate(over="ignore"):
        overflows = not (np.isfinite(np.linalg.norm(direction)) and np.all(np.isfinite(length * direction)))
    if overflows:
        raise FormatError(path, raw["direction"][0], f"bone {bname!r}: direction × length is too large "
                                                     "(the bone's vector overflows)")
    return Bone(
        name=bname,
        direction=direction,
        length=length,
        axis=axis,
        axis_order=axis_order,
        dof=dof,
        line=begin,
    )


def _root(path: str, root: dict[str, tuple[int, list[str]]], scale: float) -> tuple:
    """``(order, axis, position, orientation)`` of the ``:root`` section (keyword -> line, tokens)."""
    if "order" in root:
        no, toks = root["order"]
        root_order = tuple(t.lower() for t in toks)
        bad = [t for t in root_order if t not in ("tx", "ty", "tz", "rx", "ry", "rz")]
        if bad:
            raise FormatError(path, no, f"unknown root channel {bad[0]!r}")
    else:
        root_order = ("tx", "ty", "tz", "rx", "ry", "rz")
    root_axis = _euler_order(root["axis"][1], path, root["axis"][0]) if "axis" in root else "XYZ"
    root_position = _floats(root["position"][1], 3, "position", path, root["position"][0]) if "position" in root else np.zeros(3)
    root_orientation = (
        _floats(root["orientation"][1], 3, "orientation", path, root["orientation"][0]) * scale
        if "orientation" in root else np.zeros(3)
    )
    return root_order, root_axis, root_position, root_orientation


def _hierarchy(path: str, hierarchy: list[tuple[int, list[str]]], known: set[str]) -> tuple[dict, dict]:
    """``(parent, children)`` of the ``:hierarchy`` lines, every name one of ``known``."""
    parent: dict[str, str] = {}
    children: dict[str, list[str]] = {}
    for no, toks in hierarchy:
        up = toks[0]
        if up not in known:
            raise FormatError(path, no, f"unknown bone {up!r} in :hierarchy")
        for child in toks[1:]:
            if child not in known or child == "root":
                raise FormatError(path, no, f"unknown bone {child!r} in :hierarchy")
            if child in parent:
                raise FormatError(path, no, f"bone {child!r} has two parents in :hierarchy")
            parent[child] = up
            children.setdefault(up, []).append(child)
    return parent, children


def asf_text(skeleton: Skeleton) -> str:
    """An ASF file of ``skeleton`` that :func:`read_asf` reads back as the same
    skeleton: units, the root, every bone's direction, length, axis and dof,
    and the hierarchy, in ``:bonedata`` order; angles in the skeleton's unit,
    numbers as the shortest text of the same value (an angle in degrees goes
    through radians and back: within an ulp).  What the reader does not keep
    (``limits``, ``bodymass``, the documentation) is not written: to copy an
    ASF unchanged, copy its file."""
    deg = skeleton.angle_unit == "deg"

    def angles(values) -> str:
        return " ".join(number_text(math.degrees(v) if deg else v) for v in values)

    def numbers(values) -> str:
        return " ".join(number_text(v) for v in values)

    out = ["# ASF skeleton written by SMoFinder", ":version 1.10", f":name {skeleton.name}", ":units",
           "  mass 1.0", f"  length {number_text(skeleton.length_unit)}", f"  angle {skeleton.angle_unit}",
           ":documentation", "  written by SMoFinder", ":root"]
    if skeleton.root_order:
        out.append("  order " + " ".join(ch.upper() for ch in skeleton.root_order))
    out += [f"  axis {skeleton.root_axis}", f"  position {numbers(skeleton.root_position)}",
            f"  orientation {angles(skeleton.root_orientation)}", ":bonedata"]
    for i, bone in enumerate(skeleton.bones, 1):
        out += ["  begin", f"    id {i}", f"    name {bone.name}", f"    direction {numbers(bone.direction)}",
                f"    length {number_text(bone.length)}", f"    axis {angles(bone.axis)} {bone.axis_order}"]
        if bone.dof:
            out.append("    dof " + " ".join(bone.dof))
        out.append("  end")
    out += [":hierarchy", "  begin"]
    out += [f"    {up} {' '.join(kids)}" for up, kids in skeleton.children.items() if kids]
    out += ["  end", ""]
    return "\n".join(out)

