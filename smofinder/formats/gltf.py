"""Reader for glTF 2.0 files (``.gltf`` with its buffers, or binary ``.glb``).

A glTF animation moves *nodes*: each node has a rest translation, rotation
(a unit quaternion ``x y z w``) and scale, and an animation's channels give
some of them as keyframes in seconds (``LINEAR``, ``STEP`` or
``CUBICSPLINE``).  The skeleton read is the first skin's joints with every
node above them up to the top of the scene (an armature node's rotation and
scale included); without a skin, the animated nodes and the nodes above
them; and the plain nodes below these (bone ends; not meshes or cameras).  Each
animation that moves is a take (:func:`gltf_takes`; named by its ``name``, else
``animation<i>``); the first that moves is read unless another is asked for.

It is read into the BVH reader's :class:`~smofinder.formats.bvh.BVHSkeleton`
and :class:`~smofinder.formats.bvh.BVHMotion`, so that the BVH forward
kinematics, mappings and up-axis rules apply unchanged: every node is a
joint whose ``OFFSET`` is its rest translation (times the scales of the nodes
above it), with channels ``Zrotation Yrotation Xrotation`` (its local
rotation, animated or at rest, as Euler angles in degrees) and
``Xposition Yposition Zposition`` where its translation is animated (the
top node always).  The animation is sampled in time like a BVH file: at
``fps`` (default: the rate of its keyframes, 1 / the median step, rounded
to a whole number as BVH Frame Times are; keys sparser than 20 Hz at the
least whole multiple of their rate that reaches 30 Hz, :func:`frames_per_key`)
from its first keyframe to its last; where the keyframes are evenly spaced (to a hundredth of a step, or
float32 rounding), they are the frames, at their own times (Blender writes 119.996 Hz for
a 120 Hz scene: 1,308 frames at 120 Hz fall 0.04 frames off its keys, and
interpolating there put a kick's head 1.3e-3 of the figure's height off
its BVH source).  A sample time that falls on a keyframe to within the keyframe
times' float32 rounding (or a thousandth of a sample step) takes that
keyframe's value as it is: ``k / 120`` s has no float32 form, and
interpolating from the keyframe before would blend in up to 1e-5 of the
next frame (an error of ~5e-6 rad in a fast motion; with ``STEP``, the whole
previous frame).  A node scale other than uniform (beyond :data:`UNIFORM` of its
size: exporters write 0.99999875 for 1), or an animated scale, is refused.  The
skeleton's :attr:`~smofinder.formats.bvh.BVHSkeleton.rest` row is the nodes'
rest translations and rotations.

The reader is `pygltflib` (imported when a glTF file is read).
"""
from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from smofinder.core.errors import FormatError
from smofinder.formats.bvh import MAX_RATE, BVHMotion, BVHSkeleton, Joint, whole_rate

GLTF_SUFFIXES = (".gltf", ".glb")
ROTATION_CHANNELS = ("Zrotation", "Yrotation", "Xrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_NORMALIZE = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0}
#: A node scale whose components differ by less than this fraction is uniform (their mean).
UNIFORM = 1e-4
_PATH_TYPE = {"translation": "VEC3", "rotation": "VEC4", "scale": "VEC3"}
#: The most frames an animation is sampled into; and, sampled at most this many frames per keyframe
#: time it holds (beyond :data:`FREE_FRAMES`), so that a few keyframes far apart are no bomb.
MAX_FRAMES = 1_000_000
FRAMES_PER_KEYFRAME = 100
FREE_FRAMES = 10_000
#: Keys fewer than this many a second (Hz) are sparse (hand-keyed or reduced, which a player
#: interpolates): sampled at :data:`SPARSE_RATE` Hz or more (:func:`frames_per_key`; why: docs/rigs.md).
SPARSE_KEYS = 20.0
SPARSE_RATE = 30.0


def _load(path: str):
    import pygltflib  # lazily: only reading a glTF file needs it

    try:
        _refuse_version_1(path)
    except OSError:
        pass  # the loader says why the file cannot be read
    try:
        gltf = pygltflib.GLTF2().load(path)
    except Exception as e:  # the library's own errors: JSON, missing buffer, bad GLB header
        raise FormatError(path, None, f"not a readable glTF file: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    if gltf is None:
        raise FormatError(path, None, "not a readable glTF file")
    version = str(getattr(gltf.asset, "version", "") or "")
    if version and not version.startswith("2"):
        raise FormatError(path, None, f"glTF {version} is not read (glTF 2.0 only; re-export the file as glTF 2.0)")
    return gltf


def _refuse_version_1(path: str) -> None:
    """:class:`FormatError` saying so when ``path`` is a glTF 1.0 file (GLB header version 1, or
    ``asset.version`` 1.x), which pygltflib misreads rather than refuses."""
    import json

    with open(path, "rb") as f:
        head = f.read(12)
        if head[:4] == b"glTF":
            version = "1.0 (binary)" if int.from_bytes(head[4:8], "little") == 1 else ""
        else:
            try:
                version = str(json.loads(head + f.read(1 << 20)).get("asset", {}).get("version", ""))
            except (ValueError, AttributeError):
                return
    if version.startswith("1"):
        raise FormatError(path, None, f"glTF {version} is not read (glTF 2.0 only; re-export the file as glTF 2.0)")


def _check_uris(gltf, path: str) -> None:
    """Refuse a buffer or image URI that is absolute or leaves the file's folder
    (symbolic links followed): a glTF file reads nothing outside its folder."""
    folder = os.path.realpath(os.path.dirname(os.path.abspath(path)))
    for what, items in (("buffer", gltf.buffers), ("image", gltf.images)):
        for k, item in enumerate(items or []):
            uri = getattr(item, "uri", None)
            if not isinstance(uri, str) or not uri or uri.startswith("data:"):
                continue
            name = unquote(uri)
            target = os.path.realpath(os.path.join(folder, name))
            if os.path.isabs(name) or ":" in name.split("/")[0] or os.path.commonpath([folder, target]) != folder:
                raise FormatError(path, None, f"{what} {k} URI {uri[:80]!r} is outside the file's folder (refused)")


def _index(value, n: int) -> bool:
    """Whether ``value`` is an index into a list of ``n`` (an int, not a bool)."""
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < n


def _numbers(value, n: int) -> bool:
    """Whether ``value`` is ``n`` finite numbers."""
    return (isinstance(value, (list, tuple)) and len(value) == n
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in value))


def _check_graph(gltf, path: str) -> None:
    """Refuse, before any walk of the node tree, what would make one loop, fail
    or read out of bounds: children, skin joints, channel targets, samplers and
    accessors out of range; a node that is its own child, has two parents or
    lies on a cycle; a node translation, rotation, scale or matrix that is not
    finite numbers, a zero scale; an accessor of an animation whose values do
    not fit in its buffer view, or a view not in its buffer (as declared); a URI
    outside the file's folder (:func:`_check_uris`)."""
    _check_uris(gltf, path)
    for what in ("nodes", "accessors", "bufferViews", "buffers", "skins", "animations"):
        _no_nulls(path, what, getattr(gltf, what))
    for a, anim in enumerate(gltf.animations or []):
        _no_nulls(path, f"animation {a}'s channels", anim.channels)
        _no_nulls(path, f"animation {a}'s samplers", anim.samplers)
    nodes = gltf.nodes or []
    n = len(nodes)
    parent: dict[int, int] = {}
    for i, node in enumerate(nodes):
        for c in node.children or []:
            if not _index(c, n):
                raise FormatError(path, None, f"node {_name(nodes, i)!r} lists child {str(c)[:20]}, not a node "
                                              f"of the file's {n}")
            if c == i:
                raise FormatError(path, None, f"node {_name(nodes, i)!r} lists itself as a child")
            if c in parent:
                raise FormatError(path, None, f"node {_name(nodes, c)!r} has two parents, "
                                              f"{_name(nodes, parent[c])!r} and {_name(nodes, i)!r}")
            parent[c] = i
        for what, width in (("translation", 3), ("rotation", 4), ("scale", 3), ("matrix", 16)):
            value = getattr(node, what)
            if value is not None and not _numbers(value, width):
                raise FormatError(path, None, f"node {_name(nodes, i)!r}: its {what} is not {width} finite numbers")
        if node.scale is not None and 0.0 in node.scale:
            raise FormatError(path, None, f"node {_name(nodes, i)!r} has a zero scale {tuple(node.scale)}")
        if node.matrix is not None and not np.all(np.linalg.norm(np.reshape(node.matrix, (4, 4))[:3, :3], axis=1) > 0):
            raise FormatError(path, None, f"node {_name(nodes, i)!r} has a matrix of zero scale")
    done: set[int] = set()
    for i in range(n):  # one parent each: a cycle is a walk up that comes back
        walk, on_walk, k = [], set(), i
        while k is not None and k not in done:
            if k in on_walk:
                raise FormatError(path, None, f"node {_name(nodes, k)!r} lies on a cycle of the node tree "
                                              f"({' → '.join(_name(nodes, j) for j in walk[walk.index(k):] + [k])[:200]})")
            walk.append(k)
            on_walk.add(k)
            k = parent.get(k)
        done.update(walk)
    for k, skin in enumerate(gltf.skins or []):
        for j in list(skin.joints or []) + ([skin.skeleton] if skin.skeleton is not None else []):
            if not _index(j, n):
                raise FormatError(path, None, f"skin {k} names joint {str(j)[:20]}, not a node of the file's {n}")
    for a, anim in enumerate(gltf.animations or []):
        samplers = anim.samplers or []
        for ch in anim.channels or []:
            if not _index(ch.sampler, len(samplers)):
                raise FormatError(path, None, f"animation {a}: a channel names sampler {str(ch.sampler)[:20]}, "
                                              f"not one of its {len(samplers)}")
            if ch.target is None or (ch.target.node is not None and not _index(ch.target.node, n)):
                raise FormatError(path, None, f"animation {a}: a channel targets node "
                                              f"{str(getattr(ch.target, 'node', None))[:20]}, not a node of the file's {n}")
        for k, sampler in enumerate(samplers):
            for which in (sampler.input, sampler.output):
                _check_accessor(gltf, path, which, f"animation {a} sampler {k}")
            if sampler.interpolation not in (None, "LINEAR", "STEP", "CUBICSPLINE"):
                raise FormatError(path, None, f"animation {a} sampler {k}: unknown interpolation "
                                              f"{str(sampler.interpolation)[:20]!r}")
            keys, values = gltf.accessors[sampler.input], gltf.accessors[sampler.output]
            per_key = 3 if sampler.interpolation == "CUBICSPLINE" else 1
            if keys.type != "SCALAR" or values.count != per_key * keys.count:
                raise FormatError(path, None, f"animation {a} sampler {k}: {values.count} values for {keys.count} "
                                              f"keyframe times of type {keys.type} (want SCALAR times, "
                                              f"{'3 values' if per_key == 3 else 'a value'} per time)")
        for ch in anim.channels or []:
            want = _PATH_TYPE.get(getattr(ch.target, "path", None))
            got = gltf.accessors[samplers[ch.sampler].output].type
            if want and got != want:
                raise FormatError(path, None, f"animation {a}: the {ch.target.path} of node "
                                              f"{_name(nodes, ch.target.node) if ch.target.node is not None else None!r} "
                                              f"has values of type {got} (want {want})")


def _no_nulls(path: str, what: str, items) -> None:
    """Refuse a list of the file (``what``) that is not a list of objects (a ``null`` in it)."""
    if items is None:
        return
    if not isinstance(items, list):
        raise FormatError(path, None, f"the file's {what} are not a list")
    for k, item in enumerate(items):
        if item is None or isinstance(item, (bool, int, float, str, list, dict)):
            raise FormatError(path, None, f"the file's {what} hold {str(item)[:20]} at {k}, not an object")


def _check_accessor(gltf, path: str, index, user: str) -> None:
    """Refuse accessor ``index`` (read by ``user``) if it is not one of the file's, or its
    values do not lie inside its buffer view and the view inside its buffer (as declared)."""
    accessors, views, buffers = gltf.accessors or [], gltf.bufferViews or [], gltf.buffers or []
    if not _index(index, len(accessors)):
        raise FormatError(path, None, f"{user} reads accessor {str(index)[:20]}, not one of the file's {len(accessors)}")
    acc = accessors[index]
    if not _index(acc.bufferView, len(views)):
        raise FormatError(path, None, f"accessor {index} has buffer view {str(acc.bufferView)[:20]}, "
                                      f"not one of the file's {len(views)}")
    view = views[acc.bufferView]
    if acc.componentType not in _COMPONENTS or acc.type not in _WIDTH:
        raise FormatError(path, None, f"accessor {index}: unknown component type or type "
                                      f"({str(acc.componentType)[:20]}, {str(acc.type)[:20]})")
    if not _index(view.buffer, len(buffers)):
        raise FormatError(path, None, f"buffer view {acc.bufferView} has buffer {str(view.buffer)[:20]}, "
                                      f"not one of the file's {len(buffers)}")
    size = np.dtype(_COMPONENTS[acc.componentType]).itemsize * _WIDTH[acc.type]
    fields = (acc.count, acc.byteOffset or 0, view.byteOffset or 0, view.byteLength, view.byteStride or size,
              buffers[view.buffer].byteLength)
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in fields) or acc.count < 1:
        raise FormatError(path, None, f"accessor {index}: its count, offsets, lengths or stride are not whole numbers "
                                      f"(count {str(acc.count)[:30]})")
    count, offset, view_offset, length, stride, buffer_length = fields
    if offset + stride * (count - 1) + size > length or view_offset + length > buffer_length:
        raise FormatError(path, None, f"accessor {index}: {count} values do not fit in buffer view {acc.bufferView} "
                                      f"({length} bytes) of buffer {view.buffer} ({buffer_length} bytes)")


def _frame_count(path: str, span: float, rate: float, n_keys: int) -> int:
    """The frames sampling ``span`` seconds at ``rate`` Hz gives, refused above
    :data:`MAX_FRAMES` or :data:`FRAMES_PER_KEYFRAME` per one of the ``n_keys``
    keyframe times beyond :data:`FREE_FRAMES`, or at a rate above the BVH reader's ``MAX_RATE``."""
    frames = span * rate + 1e-3
    if not np.isfinite(frames) or frames < 0:
        raise FormatError(path, None, f"keyframe times not finite numbers (span {span} s at {rate} Hz)")
    if rate > MAX_RATE:
        raise FormatError(path, None, f"keyframes {1 / rate:.3g} s apart are a rate of over {MAX_RATE:,.0f} Hz "
                                      "(give the rate with --bvh-fps)")
    limit = min(MAX_FRAMES, max(FREE_FRAMES, FRAMES_PER_KEYFRAME * n_keys))
    if frames + 1 > limit:
        raise FormatError(path, None, f"the animation would be sampled into {frames + 1:,.0f} frames "
                                      f"({span:.6g} s at {rate:.6g} Hz from {n_keys} keyframe times): "
                                      f"at most {limit:,} (docs/rigs.md)")
    return int(np.floor(frames)) + 1


def external_buffers(path: str | Path) -> list[str]:
    """The URIs of the buffers a glTF file keeps in other files (not a GLB's own
    binary chunk, not ``data:`` URIs): what reading it would open beside it."""
    gltf = _load(str(path))
    return [b.uri for b in gltf.buffers or [] if b.uri and not b.uri.startswith("data:")]


def _accessor(gltf, path: str, index: int) -> np.ndarray:
    """An accessor's values ``(count, width)`` as floats (normalized integers scaled)."""
    try:
        acc = gltf.accessors[index]
        view = gltf.bufferViews[acc.bufferView]
        uri = gltf.buffers[view.buffer].uri
        data = gltf.get_data_from_buffer_uri(uri if uri.startswith("data:") else unquote(uri)) if uri \
            else gltf.binary_blob()
        dtype = np.dtype(_COMPONENTS[acc.componentType])
        width = _WIDTH[acc.type]
        stride = view.byteStride or dtype.itemsize * width
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        raw = np.frombuffer(data, dtype=np.uint8, count=stride * (acc.count - 1) + dtype.itemsize * width, offset=start)
        rows = np.lib.stride_tricks.as_strided(raw, shape=(acc.count, dtype.itemsize * width), strides=(stride, 1))
        values = np.ascontiguousarray(rows).view(dtype).reshape(acc.count, width).astype(np.float64)
    except (IndexError, KeyError, ValueError, TypeError, AttributeError, OSError) as e:
        raise FormatError(path, None, f"accessor {index} cannot be read ({str(e)[:120]})") from None
    if acc.normalized and dtype.type in _NORMALIZE:
        values = np.maximum(values / _NORMALIZE[dtype.type], -1.0)
    return values


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(n, 3, 3)`` of unit quaternions ``(n, 4)`` (``x y z w``)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def zyx_degrees(r: np.ndarray) -> np.ndarray:
    """Euler angles ``(n, 3)`` (degrees: z, y, x) with ``R = Rz · Ry · Rx`` for rotations ``(n, 3, 3)``."""
    y = np.arcsin(np.clip(-r[:, 2, 0], -1.0, 1.0))
    z = np.arctan2(r[:, 1, 0], r[:, 0, 0])
    x = np.arctan2(r[:, 2, 1], r[:, 2, 2])
    lock = np.hypot(r[:, 0, 0], r[:, 1, 0]) < 1e-9  # gimbal lock: z taken as 0
    z = np.where(lock, 0.0, z)
    x = np.where(lock, np.arctan2(-r[:, 1, 2], r[:, 1, 1]), x)
    return np.degrees(np.stack([z, y, x], axis=1))


def _slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    dot = np.sum(a * b, axis=1)
    b = np.where(dot[:, None] < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-6
    s = np.where(small, 1.0, np.sin(theta))
    wa = np.where(small, 1 - t, np.sin((1 - t) * theta) / s)
    wb = np.where(small, t, np.sin(t * theta) / s)
    return wa[:, None] * a + wb[:, None] * b


def _sample(times: np.ndarray, keys: np.ndarray, values: np.ndarray, how: str, rotation: bool) -> np.ndarray:
    """Values ``(len(times), width)`` of one channel at ``times`` (held before and after its keyframes)."""
    if how == "CUBICSPLINE":  # (in-tangent, value, out-tangent) per keyframe
        tangents_in, points, tangents_out = values[0::3], values[1::3], values[2::3]
    else:
        points = values
    if len(keys) == 1:
        return np.repeat(points[:1], len(times), axis=0)
    k = np.clip(np.searchsorted(keys, times, side="right") - 1, 0, len(keys) - 2)
    dt = keys[k + 1] - keys[k]
    t = np.clip((times - keys[k]) / np.where(dt > 0, dt, 1.0), 0.0, 1.0)
    if how == "STEP":
        out = np.where((t >= 1.0)[:, None], points[k + 1], points[k])
    elif how == "CUBICSPLINE":
        t2, t3 = t * t, t * t * t
        h = [2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2]
        out = (h[0][:, None] * points[k] + (h[1] * dt)[:, None] * tangents_out[k]
               + h[2][:, None] * points[k + 1] + (h[3] * dt)[:, None] * tangents_in[k + 1])
    elif rotation:
        out = _slerp(points[k], points[k + 1], t)
    else:
        out = points[k] + t[:, None] * (points[k + 1] - points[k])
    return out


def _snap(times: np.ndarray, keys: np.ndarray, step: float) -> np.ndarray:
    """``times`` with each one that lies on a keyframe time of ``keys`` (sorted)
    to within a thousandth of ``step`` or four float32 steps of the time
    replaced by that keyframe's time (module docstring)."""
    if len(keys) == 0:
        return times
    k = np.clip(np.searchsorted(keys, times), 1, max(len(keys) - 1, 1)) if len(keys) > 1 else np.zeros(len(times), int)
    below = keys[np.maximum(k - 1, 0)]
    nearest = np.where(np.abs(below - times) <= np.abs(keys[k] - times), below, keys[k])
    tolerance = np.maximum(1e-3 * step, 4.0 * np.spacing(np.abs(times).astype(np.float32)).astype(np.float64))
    return np.where(np.abs(nearest - times) <= tolerance, nearest, times)


def _take_names(gltf) -> list[str]:
    return [a.name or f"animation{i}" for i, a in enumerate(gltf.animations or [])]


def _moves(gltf, path: str, anim) -> bool:
    """Whether an animation changes any node's translation or rotation."""
    for ch in anim.channels:
        if ch.target.path in ("translation", "rotation") and ch.target.node is not None:
            values = _accessor(gltf, path, anim.samplers[ch.sampler].output)
            if len(values) > 1 and float(np.ptp(values, axis=0).max()) > 1e-7:
                return True
    return False


def gltf_takes(path: str | Path) -> list[tuple[str, bool]]:
    """``(name, moves)`` of every animation of a glTF or GLB file, in file order (module docstring)."""
    path = str(path)
    gltf = _load(path)
    return [(name, _moves(gltf, path, a)) for name, a in zip(_take_names(gltf), gltf.animations or [])]


def read_gltf_file(path: str | Path, fps: float | None = None,
                   take: str | None = None) -> tuple[BVHSkeleton, BVHMotion]:
    """The skeleton and the sampled animation ``take`` (default: the first that moves)
    of a glTF or GLB file (module docstring)."""
    path = str(path)
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps}")
    gltf = _load(path)
    _check_graph(gltf, path)
    nodes = gltf.nodes or []
    if not gltf.animations:
        raise FormatError(path, None, "no animation in the file")
    anim, take_name = _animation(gltf, path, take)
    order, index, parent = _skeleton_nodes(gltf, path, anim)
    channels = _node_channels(gltf, path, anim, index, take_name)
    rate, times = _times(path, channels, fps)
    joints, columns, rest, column = _sampled_nodes(path, nodes, order, index, parent, channels, rate, times)
    seen: set[str] = set()
    for j in joints:
        if j.name in seen:
            raise FormatError(path, None, f"node name {j.name!r} used twice in the skeleton")
        seen.add(j.name)
    values = np.concatenate(columns, axis=1)
    if not np.all(np.isfinite(values)):
        raise FormatError(path, None, "non-finite values in the animation")
    skeleton = BVHSkeleton(path, joints, column, rest=np.concatenate(rest))
    return skeleton, BVHMotion(path, values, rate, 1.0 / rate)


def _animation(gltf, path: str, take: str | None) -> tuple:
    """The animation ``take`` names (default: the first that moves) and its name."""
    take_names = _take_names(gltf)
    if take is None:
        anim = next((a for a in gltf.animations if _moves(gltf, path, a)), gltf.animations[0])
    elif take in take_names:
        anim = gltf.animations[take_names.index(take)]
    else:
        raise FormatError(path, None, f"no animation {take!r} (the file has {', '.join(map(repr, take_names))})")
    return anim, take_names[gltf.animations.index(anim)]


def _skeleton_nodes(gltf, path: str, anim) -> tuple[list[int], dict[int, int], dict[int, int]]:
    """``(order, index, parent)``: the skeleton's nodes (the skin's joints, or the animated
    nodes, the nodes above them and the plain nodes below), depth first from the top node
    above the most of them; node -> position in ``order``; node -> its parent node."""
    nodes = gltf.nodes or []
    parent = {c: i for i, n in enumerate(nodes) for c in (n.children or [])}
    if gltf.skins:
        wanted = set(gltf.skins[0].joints or [])
    else:
        wanted = {ch.target.node for ch in anim.channels if ch.target.node is not None}
    if not wanted:
        raise FormatError(path, None, "no skin joints and no animated nodes")
    keep = set()
    for i in wanted:
        while i is not None and i not in keep:
            keep.add(i)
            i = parent.get(i)
    grow = list(keep)
    while grow:  # and the plain nodes below them (bone ends), not meshes, cameras or lights
        for c in nodes[grow.pop()].children or []:
            if c not in keep and nodes[c].mesh is None and nodes[c].camera is None and not nodes[c].extensions:
                keep.add(c)
                grow.append(c)
    tops = [i for i in keep if parent.get(i) is None]
    top = max(tops, key=lambda i: sum(_below(i, j, parent) for j in wanted))
    order: list[int] = []
    stack = [top]
    while stack:  # depth first, children in file order: parents before children
        i = stack.pop()
        order.append(i)
        stack.extend(reversed([c for c in (nodes[i].children or []) if c in keep]))
    index = {n: k for k, n in enumerate(order)}
    return order, index, parent


def _node_channels(gltf, path: str, anim, index: dict[int, int], take_name: str) -> dict:
    """``(node, "translation" | "rotation" | "scale") -> (keys, values, interpolation)`` of the
    animation's channels that move nodes of the skeleton (an animated scale refused)."""
    nodes = gltf.nodes or []
    channels: dict[tuple[int, str], tuple[np.ndarray, np.ndarray, str]] = {}
    for ch in anim.channels:
        node, what = ch.target.node, ch.target.path
        if node not in index or what not in ("translation", "rotation", "scale"):
            continue  # morph weights, or nodes outside the skeleton
        sampler = anim.samplers[ch.sampler]
        keys = _accessor(gltf, path, sampler.input)[:, 0]
        values = _accessor(gltf, path, sampler.output)
        channels[node, what] = (keys, values, sampler.interpolation or "LINEAR")
    if not any(what != "scale" for _, what in channels):
        raise FormatError(path, None, f"animation {take_name!r} moves no node of the skeleton")
    for (node, what), (_, values, how) in channels.items():
        if what == "scale" and not np.allclose(values[1::3] if how == "CUBICSPLINE" else values, 1.0, atol=1e-6):
            raise FormatError(path, None, f"node {_name(nodes, node)!r} has an animated scale (not supported)")
    return channels


def _times(path: str, channels: dict, fps: float | None) -> tuple[float, np.ndarray]:
    """The frame rate (``fps``, or the keys' own rate times its :func:`frames_per_key`) and the times the
    animation is sampled at."""
    keys = np.concatenate([k for k, _, _ in channels.values()])
    distinct = np.unique(keys)
    start, end = float(distinct[0]), float(distinct[-1])
    if fps is None and _evenly_spaced(distinct):  # the keys are frames; the rate from their whole span,
        keyed = whole_rate((len(distinct) - 1) / (end - start))  # float32 steps being coarse
        per_key = frames_per_key(keyed)
        _frame_count(path, end - start, keyed * per_key, len(distinct))  # the same limits
        return keyed * per_key, _between(distinct, per_key)
    if fps is not None:
        rate = float(fps)
    else:
        steps = np.concatenate([np.diff(np.unique(k)) for k, _, _ in channels.values()])
        steps = steps[steps > 1e-9]
        keyed = whole_rate(1.0 / float(np.median(steps))) if len(steps) else 30.0
        rate = keyed * frames_per_key(keyed)
    return rate, start + np.arange(_frame_count(path, end - start, rate, len(distinct))) / rate


def frames_per_key(keyed: float) -> int:
    """Frames sampled per key step of an animation keyed at ``keyed`` Hz: 1, or, for keys
    sparser than :data:`SPARSE_KEYS`, the fewest that reach :data:`SPARSE_RATE` (at most
    :data:`FRAMES_PER_KEYFRAME`), so that its keys stay frames and the motion between them
    is read as a player interpolates it."""
    if keyed >= SPARSE_KEYS:
        return 1
    return min(int(np.ceil(SPARSE_RATE / keyed - 1e-9)), FRAMES_PER_KEYFRAME)


def _between(keys: np.ndarray, per_key: int) -> np.ndarray:
    """``keys`` (sorted) with each step between two cut into ``per_key`` equal ones."""
    if per_key == 1:
        return keys
    inner = keys[:-1, None] + np.diff(keys)[:, None] * (np.arange(per_key) / per_key)
    return np.concatenate((inner.ravel(), keys[-1:]))


def _evenly_spaced(keys: np.ndarray) -> bool:
    """Whether ``keys`` (sorted, distinct) are evenly spaced, each within a hundredth of a
    step of its place (or four float32 steps of its time): then they are the frames
    themselves, so that a rate a little off the rounded one never drifts off them,
    however long the take."""
    if len(keys) < 2:
        return False
    step = (keys[-1] - keys[0]) / (len(keys) - 1)
    tolerance = np.maximum(0.01 * step, 4.0 * np.spacing(np.abs(keys).astype(np.float32)).astype(np.float64))
    return bool(step > 0 and np.all(np.abs(keys - (keys[0] + np.arange(len(keys)) * step)) <= tolerance))


def _sampled_nodes(path: str, nodes: list, order: list[int], index: dict[int, int], parent: dict[int, int],
                   channels: dict, rate: float, times: np.ndarray) -> tuple[list, list, list, int]:
    """``(joints, value columns, rest values, columns in all)`` of the skeleton's nodes, sampled at ``times``."""
    joints, columns, rest, scale = [], [], [], {}
    column = 0
    for k, i in enumerate(order):
        node = nodes[i]
        s = np.array(node.scale if node.scale is not None else (1.0, 1.0, 1.0), dtype=np.float64)
        if node.matrix is not None and not np.allclose(node.matrix, np.eye(4).ravel()):
            t, r, s = _decompose(np.array(node.matrix, dtype=np.float64).reshape(4, 4).T, path, nodes, i)
        else:
            t = np.array(node.translation if node.translation is not None else (0.0, 0.0, 0.0), dtype=np.float64)
            r = np.array(node.rotation if node.rotation is not None else (0.0, 0.0, 0.0, 1.0), dtype=np.float64)
        if not np.all(np.abs(s - s.mean()) <= UNIFORM * np.abs(s).max()):
            raise FormatError(path, None, f"node {_name(nodes, i)!r} has a non-uniform scale "
                                          f"({', '.join(f'{v:.9g}' for v in s)}; not supported)")
        s = np.full(3, s.mean())
        up = parent.get(i) if k else None
        factor = scale.get(up, 1.0)  # the scales of the nodes above this one
        scale[i] = factor * float(s[0])
        moved = (i, "translation") in channels or k == 0
        names = (POSITION_CHANNELS if moved else ()) + ROTATION_CHANNELS
        joints.append(Joint(_name(nodes, i), index[up] if up is not None else -1, t * factor, names, column, 0))
        pos = (_sample(_snap(times, channels[i, "translation"][0], 1.0 / rate), *channels[i, "translation"], False)
               if (i, "translation") in channels else np.repeat(t[None], len(times), axis=0)) * factor
        rot = (_sample(_snap(times, channels[i, "rotation"][0], 1.0 / rate), *channels[i, "rotation"], True)
               if (i, "rotation") in channels else np.repeat(r[None], len(times), axis=0))
        columns.append(np.concatenate(([pos] if moved else []) + [zyx_degrees(_quat_matrix(rot))], axis=1))
        rest.append(np.concatenate(([t * factor] if moved else []) + [zyx_degrees(_quat_matrix(r[None]))[0]]))
        column += len(names)
    return joints, columns, rest, column


def _below(top: int, node: int, parent: dict[int, int]) -> bool:
    while node is not None:
        if node == top:
            return True
        node = parent.get(node)
    return False


def _name(nodes: list, i: int) -> str:
    return nodes[i].name or f"node{i}"


def _decompose(m: np.ndarray, path: str, nodes: list, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Translation, rotation quaternion and scale of a node's ``matrix`` (no shear)."""
    t = m[:3, 3].copy()
    s = np.linalg.norm(m[:3, :3], axis=0)
    r = m[:3, :3] / s
    if np.linalg.det(r) < 0:
        raise FormatError(path, None, f"node {_name(nodes, i)!r} has a mirroring matrix (not supported)")
    w = np.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    return t, np.array([x, y, z, w]), s
