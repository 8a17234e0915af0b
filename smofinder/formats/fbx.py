"""Reader for FBX files (binary 7.x, and ASCII where the loader reads it).

The loader is `ufbx <https://github.com/ufbx/ufbx>`_ (pip ``ufbx``, imported
when an FBX file is read), given the file's bytes: no other file is ever
opened (no external textures, caches or videos).  It evaluates an animation
stack at a time as FBX does, with every node's pre- and post-rotation,
pivots, scaling and inherit mode.

The skeleton read is every bone of the file (a node with a ``LimbNode``
attribute) with every node above it up to the scene root (an ``Armature``
null and its unit scale included), one tree: where bones hang from several
top nodes, the top that holds the most bones.  Each *animation stack that
moves* is a take (:func:`fbx_takes`); a stack whose bones stay put (the
static ``Take 001`` some exporters write beside the real one) is none.

Each stack is sampled like a BVH file, at the file's frame rate (or ``fps``)
from the stack's start to its end, in the file's own units and axes (the
rate the motion reports is rounded to a whole number within 0.01 %, as BVH
Frame Times are, but the frames are the file's own: Blender writes 120.0048
Hz for a 120 Hz scene, whose keys 1,308 frames at 120 Hz miss by 0.04 of a
frame, enough to put a kick's head 1.2e-3 of the figure's height off), and
read into the BVH reader's shapes (:class:`~smofinder.formats.bvh.BVHSkeleton`,
:class:`~smofinder.formats.bvh.BVHMotion`), so that the BVH kinematics,
mappings and up-axis rules apply unchanged.  Each node's world matrix is
taken apart into a world position and a world rotation (the nearest
rotation, so that scales and shears of the file never reach the angles),
the rotation taken relative to the node's own at rest (so that, as in a BVH
file, every joint's frame is the world's at rest and the offsets are the
rest pose), and each node gets the rotation and the translation that put it
there from its parent's: ``Zrotation Yrotation Xrotation`` always,
``X/Y/Zposition`` where that translation changes during the stack (the top
node always); its ``OFFSET`` is its translation: the stack's where it does
not change, else the rest pose's.  The forward
kinematics of the result gives the loader's world positions to rounding.
The skeleton's :attr:`~smofinder.formats.bvh.BVHSkeleton.rest` row is the
file's rest pose (the nodes as the file lists them, before any stack).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from smofinder.core.errors import FormatError
from smofinder.formats.bvh import BVHMotion, BVHSkeleton, Joint, whole_rate
from smofinder.formats.gltf import POSITION_CHANNELS, ROTATION_CHANNELS, zyx_degrees

FBX_SUFFIXES = (".fbx",)
#: A take whose bones move less than this fraction of the figure's size is static (no motion).
STILL = 1e-4
#: The most frames a stack is sampled into: a longer one is refused (a stack end far past its keys).
MAX_FRAMES = 1_000_000


class _Scene:
    """A loaded FBX scene and every wrapper object fetched from it.

    The ``ufbx`` bindings (0.0.x) crash (a segmentation fault) when an element
    is fetched after the Python object fetched for it before was released, and
    also when a scene loaded after another one was freed puts its elements
    where the old ones were.  So each wrapper of the scene is fetched once and
    kept (``self.keep``), each evaluated frame's nodes fetched once, and a scene
    is only ever loaded in a process of its own (:func:`_isolated`) that ends
    when the file is read: should the loader still crash, only that process
    dies, and the file is refused with the reason."""

    def __init__(self, path: str):
        import ufbx  # lazily: only reading an FBX file needs it

        self.path = path
        data = Path(path).read_bytes()
        try:
            self.scene = ufbx.load_memory(data, ignore_geometry=True, ignore_embedded=True,
                                          load_external_files=False)
        except ufbx.UfbxError as e:
            raise FormatError(path, None, f"not a readable FBX file ({str(e).splitlines()[0] or type(e).__name__})") from None
        self.keep: list = []
        settings = self._k(self.scene.settings)
        self.fps = float(settings.frames_per_second)
        nodes = self._k(self.scene.nodes)
        self.nodes = [self._k(nodes[i]) for i in range(len(nodes))]
        self.parent = [self._index(self._k(n.parent)) for n in self.nodes]
        self.is_bone = [self._k(n.bone) is not None for n in self.nodes]
        stacks = self._k(self.scene.anim_stacks)
        self.stacks = [self._k(stacks[i]) for i in range(len(stacks))]
        self.anims = [self._k(s.anim) for s in self.stacks]
        self.stack_names = [s.name for s in self.stacks]

    def _k(self, x):
        self.keep.append(x)
        return x

    def _index(self, node) -> int:
        return -1 if node is None or node.is_root else int(node.typed_id)

    def world(self, stack: int | None, times: np.ndarray, nodes: list[int]) -> np.ndarray:
        """World matrices ``(len(times), len(nodes), 4, 3)`` (columns x, y, z, translation) of ``nodes``
        at ``times`` (seconds) of stack ``stack``; ``None``: as the file lists them (the rest pose)."""
        out = np.empty((len(times), len(nodes), 4, 3))
        for f, t in enumerate(times):
            if stack is None:
                scene = [self.nodes[i] for i in nodes]
            else:
                evaluated = self.scene.evaluate(self.anims[stack], float(t))
                listed = evaluated.nodes
                scene = [listed[i] for i in nodes]  # each fetched once, released with its evaluated scene
            for k, node in enumerate(scene):
                out[f, k] = node.node_to_world
        return out


def _skeleton_nodes(scene: _Scene) -> list[int]:
    """The nodes of the skeleton (module docstring), parents before children, children in file order."""
    bones = [i for i, b in enumerate(scene.is_bone) if b]
    if not bones:
        raise FormatError(scene.path, None, "no skeleton: the file has no bones (LimbNode)")
    keep: set[int] = set()
    for i in bones:
        while i >= 0 and i not in keep:
            keep.add(i)
            i = scene.parent[i]
    children: dict[int, list[int]] = {}
    for i in sorted(keep):
        children.setdefault(scene.parent[i], []).append(i)
    tops = children.get(-1, [])

    def below(top: int) -> list[int]:
        order, stack = [], [top]
        while stack:
            i = stack.pop()
            order.append(i)
            stack.extend(reversed(children.get(i, [])))
        return order

    trees = [below(t) for t in tops]
    return max(trees, key=lambda tree: sum(scene.is_bone[i] for i in tree))


def _times(scene: _Scene, stack: int, fps: float) -> np.ndarray:
    s = scene.stacks[stack]
    start, end = float(s.time_begin), float(s.time_end)
    n = int(np.floor((end - start) * fps + 1e-3)) + 1
    if not (np.isfinite(n) and 0 < n <= MAX_FRAMES):
        raise FormatError(scene.path, None, f"stack {s.name!r} lasts {end - start:g} s: over {MAX_FRAMES} frames")
    return start + np.arange(n) / fps


def _own_rate(scene: _Scene, fps: float | None) -> float:
    """The rate the frames are sampled at: ``fps``, or the file's own (30 Hz if it has none)."""
    if fps is not None:
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps}")
        return float(fps)
    return scene.fps if np.isfinite(scene.fps) and scene.fps > 0 else 30.0


def _moves(scene: _Scene, stack: int, nodes: list[int]) -> bool:
    s = scene.stacks[stack]
    times = np.linspace(float(s.time_begin), float(s.time_end), 9)
    p = scene.world(stack, times, nodes)[:, :, 3]
    size = float(np.ptp(p[0], axis=0).max()) or 1.0
    return bool(np.abs(p - p[:1]).max() > STILL * size)


def fbx_takes(path: str | Path) -> list[tuple[str, bool]]:
    """``(name, moves)`` of every animation stack of an FBX file, in file order (module docstring)."""
    return _isolated(_takes_of, str(path))


def fbx_rate(path: str | Path) -> float:
    """The frame rate an FBX file's stacks are sampled at (module docstring), without sampling them."""
    return _isolated(lambda p: whole_rate(_own_rate(_Scene(p), None)), str(path))


def _takes_of(path: str) -> list[tuple[str, bool]]:
    scene = _Scene(path)
    nodes = _skeleton_nodes(scene)
    return [(name, _moves(scene, k, nodes)) for k, name in enumerate(scene.stack_names)]


def _isolated(fn, path: str, *args):
    """``fn(path, *args)`` in a forked child process (:class:`_Scene`), its answer (plain data)
    sent back through a pipe; a :class:`FormatError` raised there is raised here, and a child
    that dies (the loader crashing on the file, or running out of memory) is this file's
    FormatError.  Where there is no ``fork``, in this process."""
    if not hasattr(os, "fork"):
        return fn(path, *args)
    import pickle
    import signal
    import warnings

    read_end, write_end = os.pipe()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # fork with threads: the child only reads the file
        pid = os.fork()
    if pid == 0:  # the child: answer, and end without running the parent's clean-up
        code = 0
        try:
            os.close(read_end)
            try:
                answer = ("ok", fn(path, *args))
            except FormatError as e:
                answer = ("format", (e.path, e.line, e.problem))
            except Exception as e:  # noqa: BLE001  one strange file is its own error, never the caller's crash
                answer = ("error", f"{type(e).__name__}: {e}")
            with os.fdopen(write_end, "wb") as out:
                pickle.dump(answer, out, protocol=pickle.HIGHEST_PROTOCOL)
        except BaseException:  # noqa: BLE001
            code = 1
        os._exit(code)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as answer_pipe:
        data = answer_pipe.read()
    _, status = os.waitpid(pid, 0)
    if not data:
        how = (f"signal {signal.Signals(os.WTERMSIG(status)).name}" if os.WIFSIGNALED(status)
               else f"exit status {os.waitstatus_to_exitcode(status)}")
        raise FormatError(path, None, f"the FBX loader (ufbx) failed on this file ({how})")
    kind, value = pickle.loads(data)
    if kind == "format":
        raise FormatError(*value)
    if kind == "error":
        raise FormatError(path, None, f"cannot read it ({value})")
    return value


def _rotations(m: np.ndarray) -> np.ndarray:
    """The nearest rotations ``(..., 3, 3)`` to matrices ``(..., 3, 3)`` (polar decomposition;
    a mirroring matrix gives the rotation of its mirror image through the smallest axis)."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, 2] *= d[..., None]
    return u @ vt


def read_fbx_file(path: str | Path, fps: float | None = None,
                  take: str | None = None) -> tuple[BVHSkeleton, BVHMotion]:
    """The skeleton and the sampled animation stack ``take`` (default: the first that moves)
    of an FBX file (module docstring)."""
    path = str(path)
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps}")
    names, parents, rate, world, rest = _isolated(_sample, path, fps, take)
    for what, matrices in (("the rest pose", rest), (f"stack {take or 'the first that moves'!r}", world)):
        if not np.all(np.isfinite(matrices)):  # before any decomposition: an SVD of them would fail
            bad = names[int(np.flatnonzero(~np.isfinite(matrices).all(axis=(0, 2, 3)))[0])]
            raise FormatError(path, None, f"non-finite transforms in {what} (node {bad!r} first)")
    index = {n: k for k, n in enumerate(parents)}
    parent = np.array([index.get(q, -1) for q in parents.values()])
    aligned = _rotations(np.swapaxes(rest[0, :, :3], -1, -2))  # each node's world rotation at rest
    local_r, local_t = _local(world, parent, aligned)
    rest_r, rest_t = _local(rest, parent, aligned)
    size = float(np.ptp(world[0, :, 3], axis=0).max()) or 1.0
    moved = np.ptp(local_t, axis=0).max(axis=1) > 1e-9 * size
    moved[0] = True
    joints, columns, rest_columns, seen = [], [], [], set()
    column = 0
    for k, name in enumerate(names):
        if name in seen:
            raise FormatError(path, None, f"node name {name!r} used twice in the skeleton")
        seen.add(name)
        channels = (POSITION_CHANNELS if moved[k] else ()) + ROTATION_CHANNELS
        offset = rest_t[0, k] if moved[k] else local_t[0, k]  # a fixed translation: the stack's own
        joints.append(Joint(name, int(parent[k]), offset.copy(), channels, column, 0))
        angles = zyx_degrees(local_r[:, k])
        columns.append(np.concatenate([local_t[:, k], angles], axis=1) if moved[k] else angles)
        rest_angles = zyx_degrees(rest_r[:, k])
        rest_columns.append(np.concatenate([rest_t[:, k], rest_angles], axis=1) if moved[k] else rest_angles)
        column += len(channels)
    values = np.concatenate(columns, axis=1)
    if not np.all(np.isfinite(values)):
        raise FormatError(path, None, f"non-finite values in stack {take or 'the first that moves'!r}")
    skeleton = BVHSkeleton(path, joints, column, rest=np.concatenate(rest_columns, axis=1)[0])
    return skeleton, BVHMotion(path, values, rate, 1.0 / rate)


def _sample(path: str, fps: float | None, take: str | None):
    """What :func:`read_fbx_file` needs of the loader, as plain data (run by :func:`_isolated`):
    the skeleton's node names, ``{node: parent node}`` in order, the rate, and the world matrices
    of its nodes in every sampled frame and at rest."""
    scene = _Scene(path)
    nodes = _skeleton_nodes(scene)
    if not scene.stacks:
        raise FormatError(path, None, "no animation stack in the file")
    if take is None:
        stack = next((k for k in range(len(scene.stacks)) if _moves(scene, k, nodes)), None)  # the first only
        if stack is None:
            raise FormatError(path, None, f"no animation stack moves the skeleton ({', '.join(scene.stack_names)})")
    elif take in scene.stack_names:
        stack = scene.stack_names.index(take)
    else:
        raise FormatError(path, None, f"no animation stack {take!r} (the file has {', '.join(map(repr, scene.stack_names))})")
    own = _own_rate(scene, fps)
    rate = own if fps is not None else whole_rate(own)  # the rate reported; the frames are the file's (module docstring)
    times = _times(scene, stack, own)
    names = [scene.nodes[n].name or f"node{n}" for n in nodes]
    return names, {n: scene.parent[n] for n in nodes}, rate, scene.world(stack, times, nodes), \
        scene.world(None, np.zeros(1), nodes)


def _local(world: np.ndarray, parent: np.ndarray, aligned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations ``(n, J, 3, 3)`` and translations ``(n, J, 3)`` of nodes whose world matrices are
    ``world`` ``(n, J, 4, 3)``: the rotation and translation that take each node from its parent, each
    node's frame turned by its rest world rotation ``aligned`` ``(J, 3, 3)`` so that at rest every
    node's frame is the world's (as a BVH file's joints are: its offsets the rest pose)."""
    r = _rotations(np.swapaxes(world[:, :, :3], -1, -2)) @ np.swapaxes(aligned, -1, -2)
    p = world[:, :, 3]
    has = parent >= 0
    up = np.where(has, parent, 0)
    pr = np.where(has[None, :, None, None], r[:, up], np.eye(3))
    pp = np.where(has[None, :, None], p[:, up], 0.0)
    local_r = np.swapaxes(pr, -1, -2) @ r
    local_t = np.einsum("njba,njb->nja", pr, p - pp)
    return local_r, local_t
