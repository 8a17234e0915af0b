"""A glTF 2.0 writer for tests: a BVH take as a skinless node animation.

Each BVH node becomes a glTF node (translation = its OFFSET, rest rotation
identity); each frame's local rotations become quaternion keyframes
(``LINEAR``, or ``STEP``) and the position channels translation keyframes, at the take's
frame times.  Written with pygltflib, as a ``.glb`` or a ``.gltf`` with its
buffer embedded as a data URI.  Float32 accessors, as glTF wants.

Float32 keeps a quaternion to about 6e-8 per component, so a joint's local
rotation as read back is off by up to ~1e-7 rad.  Written naively, these
errors add up along a chain (a hand's direction is off by the sum of the
errors of the eight joints above it).  So each joint's keyframe is its
rotation relative to its parent's rotation *as a reader will rebuild it*
from the float32 keyframes already written (error feedback, parents
first): every node's world rotation is then off by one rounding, not by
the sum of its chain's.
"""
from __future__ import annotations

import base64
from pathlib import Path

import numpy as np

from smofinder.formats.bvh import BVHMotion, BVHSkeleton


def _axis(axis: int, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    r = np.zeros(angle.shape + (3, 3))
    a, b = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., a, a] = r[..., b, b] = c
    r[..., a, b], r[..., b, a] = -s, s
    return r


def _quaternions(r: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(n, 4)`` (x y z w) of rotations ``(n, 3, 3)``, sign-continuous."""
    w = np.sqrt(np.maximum(0.0, 1 + r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2])) / 2
    x = np.copysign(np.sqrt(np.maximum(0.0, 1 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2])) / 2, r[:, 2, 1] - r[:, 1, 2])
    y = np.copysign(np.sqrt(np.maximum(0.0, 1 - r[:, 0, 0] + r[:, 1, 1] - r[:, 2, 2])) / 2, r[:, 0, 2] - r[:, 2, 0])
    z = np.copysign(np.sqrt(np.maximum(0.0, 1 - r[:, 0, 0] - r[:, 1, 1] + r[:, 2, 2])) / 2, r[:, 1, 0] - r[:, 0, 1])
    q = np.stack([x, y, z, w], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    for i in range(1, len(q)):
        if q[i] @ q[i - 1] < 0:
            q[i] = -q[i]
    return q


def local_rotations(skeleton: BVHSkeleton, motion: BVHMotion) -> np.ndarray:
    """Local rotation of every node ``(n_frames, n_nodes, 3, 3)`` (channels in file order)."""
    n = motion.n_frames
    out = np.tile(np.eye(3), (n, len(skeleton.joints), 1, 1))
    for j, joint in enumerate(skeleton.joints):
        for k, channel in enumerate(joint.channels):
            if channel.endswith("rotation"):
                out[:, j] = out[:, j] @ _axis("XYZ".index(channel[0]), np.radians(motion.values[:, joint.column + k]))
    return out


def _decoded(q32: np.ndarray) -> np.ndarray:
    """The rotations ``(n, 3, 3)`` a reader rebuilds from float32 quaternions ``(n, 4)`` (x y z w):
    the float32 numbers as float64, normalised."""
    q = q32.astype(np.float64)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def keyframe_quaternions(skeleton: BVHSkeleton, motion: BVHMotion) -> np.ndarray:
    """Float32 quaternion keyframes ``(n_frames, n_nodes, 4)`` of every node's local
    rotation, each relative to its parent's rotation as rebuilt from the float32
    keyframes of the nodes above it (module docstring: error feedback)."""
    local = local_rotations(skeleton, motion)
    world = np.empty_like(local)  # the exact world rotations
    rebuilt = np.empty_like(local)  # as a reader rebuilds them from the float32 keyframes
    out = np.empty(local.shape[:2] + (4,), dtype=np.float32)
    for j, joint in enumerate(skeleton.joints):  # parents come before children
        up = joint.parent
        world[:, j] = local[:, j] if up < 0 else world[:, up] @ local[:, j]
        wanted = world[:, j] if up < 0 else rebuilt[:, up].transpose(0, 2, 1) @ world[:, j]
        out[:, j] = _quaternions(wanted).astype(np.float32)
        rebuilt[:, j] = _decoded(out[:, j]) if up < 0 else rebuilt[:, up] @ _decoded(out[:, j])
    return out


def write_gltf(skeleton: BVHSkeleton, motion: BVHMotion, path: str | Path, interpolation: str = "LINEAR") -> Path:
    """Write ``motion`` on ``skeleton`` to ``path`` (``.glb`` or ``.gltf``), its
    samplers' ``interpolation`` ``LINEAR`` or ``STEP``."""
    import pygltflib as g

    path = Path(path)
    n = motion.n_frames
    times = (np.arange(n) / motion.fps).astype(np.float32)
    quaternions = keyframe_quaternions(skeleton, motion)
    blobs: list[bytes] = []
    accessors, views = [], []

    def add(array: np.ndarray, kind: str, minmax: bool = False) -> int:
        data = np.ascontiguousarray(array, dtype=np.float32).tobytes()
        offset = sum(len(b) for b in blobs)
        blobs.append(data + b"\0" * (-len(data) % 4))
        views.append(g.BufferView(buffer=0, byteOffset=offset, byteLength=len(data)))
        extra = {"min": [float(array.min())], "max": [float(array.max())]} if minmax else {}
        accessors.append(g.Accessor(bufferView=len(views) - 1, componentType=g.FLOAT, count=len(array), type=kind, **extra))
        return len(accessors) - 1

    time_acc = add(times, g.SCALAR, minmax=True)
    nodes, samplers, channels = [], [], []
    for j, joint in enumerate(skeleton.joints):
        kids = [i for i, other in enumerate(skeleton.joints) if other.parent == j]
        nodes.append(g.Node(name=joint.name, translation=[float(v) for v in joint.offset], children=kids or None))
        if joint.end_site:
            continue
        samplers.append(g.AnimationSampler(input=time_acc, output=add(quaternions[:, j], g.VEC4),
                                           interpolation=interpolation))
        channels.append(g.AnimationChannel(sampler=len(samplers) - 1, target=g.AnimationChannelTarget(node=j, path="rotation")))
        pos = [k for k, c in enumerate(joint.channels) if c.endswith("position")]
        if pos:
            t = np.tile(joint.offset, (n, 1))
            for k in pos:
                t[:, "XYZ".index(joint.channels[k][0])] = motion.values[:, joint.column + k]
            samplers.append(g.AnimationSampler(input=time_acc, output=add(t, g.VEC3), interpolation=interpolation))
            channels.append(g.AnimationChannel(sampler=len(samplers) - 1,
                                               target=g.AnimationChannelTarget(node=j, path="translation")))
    blob = b"".join(blobs)
    gltf = g.GLTF2(scene=0, scenes=[g.Scene(nodes=[0])], nodes=nodes, accessors=accessors, bufferViews=views,
                   animations=[g.Animation(name="take", samplers=samplers, channels=channels)])
    if path.suffix.lower() == ".glb":
        gltf.buffers = [g.Buffer(byteLength=len(blob))]
        gltf.set_binary_blob(blob)
        gltf.save_binary(str(path))
    else:
        uri = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
        gltf.buffers = [g.Buffer(byteLength=len(blob), uri=uri)]
        gltf.save_json(str(path))
    return path
