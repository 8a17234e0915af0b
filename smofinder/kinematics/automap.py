"""The automatic mapping: which joints of a humanoid rig carry the canonical
CMU bones, found from the hierarchy's shape when no shipped mapping names them.

Topology first, then one pose (the rest pose; else each frame looked at in
which the figure stands upright, the reading most of them give):

* the **root** is the joint where two similar chains (the legs: as many
  joints, lengths within 25 %, at least 3 joints each) and a third branch
  (the spine) meet, the spine reaching a joint where two more similar
  chains (the arms) and a neck branch meet;
* the legs end lowest: in the pose, the feet are the lowest points, the
  hands above them and the head above the root (a quadruped's front legs end
  as low as its hind legs, and its head is level with its hips: refused);
* along a leg: the thigh starts at the first joint from which the chain goes
  down steeply, the ankle is the first joint below a fifth of the hip's
  height, each at the first place either leg shows it (the legs are a pair,
  joint for joint: a thigh swung out in a stride or a kick does not go down
  steeply, a raised foot is not low), the knee the joint halfway along the
  chain between them, the toes the joint after the ankle;
* along an arm: the wrist is the first joint with two or more finger chains
  (a twist bone lying on its parent's bone, or starting at its joint and
  lying along the bone, is no finger), the elbow the joint
  whose distance along the chain to the wrist is closest to 0.3 leg lengths,
  the shoulder the joint before it closest to 1.15 forearm lengths; a joint
  before the shoulder is the clavicle; the longest finger chain is the hand
  and fingers, the finger chain most off its line the thumb;
* the spine joints between root and arms give lowerback, upperback and
  thorax; the neck chain lowerneck, upperneck and head;
* left and right from the facing direction (the feet point forward; left
  is up × forward), the names (``Left``, ``L``, ``_l``, ``.L`` …) deciding
  only when the pose cannot; the arms' sides from the legs' (the left arm is
  the one on the left hip's side).

Joints named like ends (``HeadTop_End``, ``Bip01_HeadNub``, ``…Tip``) count as
End Sites.  A toe base with a chain per toe ends at the middle toe; a
zero-length helper where the head joint is (iClone's ``CC_Base_FacialBone``)
is not the head.  :func:`auto_joints` returns canonical bone → joint name
(and the ends the default rule would not find);
:mod:`smofinder.kinematics.mapping` resolves it as any other mapping.
"""
from __future__ import annotations

import re
from typing import TYPE_CHECKING

import numpy as np

from smofinder.core.constants import CANONICAL_BONES

if TYPE_CHECKING:
    from smofinder.formats.bvh import BVHSkeleton

_THUMB = re.compile(r"thumb|finger0$|finger1-1|finger1metacarpal", re.I)
END_NAME = re.compile(r"(end|nub|tip|top)$", re.I)
"""A joint named like this, with nothing but End Sites below it, is a bone end (``HeadTop_End``, ``Bip01_HeadNub``)."""
_LEFT = re.compile(r"(^|[^a-z])(l|left|gauche|links|izquierd[oa]|sinistr[oa])([^a-z]|$)|^left|left$|^l(?=[A-Z])"
                   r"|(?<=[a-z])Left", re.I)
_RIGHT = re.compile(r"(^|[^a-z])(r|right|droite?|rechts|derech[oa]|destr[oa])([^a-z]|$)|^right|right$|^r(?=[A-Z])"
                    r"|(?<=[a-z])Right", re.I)
SIMILAR = 0.75  # shorter / longer of two chains that may be a pair of legs or arms
STEEP = 0.7  # a thigh goes down at least this steeply (cosine to the down direction)
ANKLE = 0.2  # the ankle is the first leg joint below this fraction of the hip's height
MAX_BRANCHES = 16  # a joint with more limb-sized branches than this is no hip or chest (bounds the pairs tried)


class NotHumanoid(ValueError):
    """The hierarchy is not a humanoid the automatic mapping can read (one-line reason)."""


def _side_hint(name: str) -> str:
    """``"l"``, ``"r"`` or ``""``: what a joint name says of its side."""
    core = name.rsplit(":", 1)[-1]
    left, right = bool(_LEFT.search(core)), bool(_RIGHT.search(core))
    return "l" if left and not right else "r" if right and not left else ""


class _Tree:
    """The hierarchy in one pose: children, subtree sizes and reaches, chains."""

    def __init__(self, skeleton: "BVHSkeleton", pose: np.ndarray):
        self.joints, self.p = skeleton.joints, pose
        n = len(self.joints)
        self.children: list[list[int]] = [[] for _ in range(n)]
        for i, j in enumerate(self.joints):
            if j.parent >= 0:
                self.children[j.parent].append(i)
        self.end = [j.end_site or (not any(not self.joints[c].end_site for c in self.children[i])
                                   and bool(END_NAME.search(j.name))) for i, j in enumerate(self.joints)]
        parents = np.array([max(j.parent, 0) for j in self.joints], dtype=int)
        self._seg = np.where([j.parent >= 0 for j in self.joints], np.linalg.norm(pose - pose[parents], axis=1), 0.0)
        self._memo: dict[tuple, object] = {}  # branches, pairs and main children, asked for again and again
        self.size = np.zeros(n, dtype=int)  # joints (not ends) in the subtree
        self.reach = np.zeros(n)  # longest distance along the tree to a leaf
        for i in range(n - 1, -1, -1):  # children come after parents
            self.size[i] = (not self.end[i]) + sum(self.size[c] for c in self.children[i])
            self.reach[i] = max((self.reach[c] + self.seg(c) for c in self.children[i]), default=0.0)
        self.scale = float(np.ptp(pose, axis=0).max()) or 1.0

    def seg(self, i: int) -> float:
        return float(self._seg[i])

    def _memoized(self, key: tuple, compute):
        if key not in self._memo:
            self._memo[key] = compute()
        return self._memo[key]

    def main_child(self, i: int) -> int:
        kids = self.children[i]
        return self._memoized(("main", i), lambda: max(kids, key=lambda c: self.reach[c] + self.seg(c)) if kids else -1)

    def chain(self, i: int) -> list[int]:
        out = [i]
        while (c := self.main_child(out[-1])) >= 0:
            out.append(c)
        return out

    def branches(self, i: int) -> list[int]:
        """Children whose branch is long enough to be a limb, neck or spine."""
        return self._memoized(("branches", i), lambda: [c for c in self.children[i] if self.reach[c] + self.seg(c)
                                                         > 0.08 * self.scale and self.size[c] > 0])

    def pairs(self, i: int, min_size: int) -> list[tuple[int, int]]:
        """Pairs of similar branches of ``i`` (none above :data:`MAX_BRANCHES` branches)."""
        return self._memoized(("pairs", i, min_size), lambda: self._pairs(i, min_size))

    def _pairs(self, i: int, min_size: int) -> list[tuple[int, int]]:
        kids = self.branches(i)
        if len(kids) > MAX_BRANCHES:
            return []
        out = []
        for k, a in enumerate(kids):
            for b in kids[k + 1:]:
                la, lb = self.reach[a] + self.seg(a), self.reach[b] + self.seg(b)
                if self.size[a] == self.size[b] >= min_size and min(la, lb) >= SIMILAR * max(la, lb):
                    out.append((a, b))
        return out

    def arc(self, chain: list[int], i: int, j: int) -> float:
        """Length along ``chain`` from its ``i``-th node to its ``j``-th."""
        return float(sum(np.linalg.norm(self.p[chain[k + 1]] - self.p[chain[k]]) for k in range(i, j)))

    def joints_of(self, chain: list[int]) -> list[int]:
        return [c for c in chain if not self.end[c]]


def _find_bodies(t: _Tree) -> list[tuple[int, int, tuple[int, int], int, int, tuple[int, int], int]]:
    """Every ``(root, leg base, legs, spine child, chest, arms, neck child)`` the topology
    allows, the likeliest first (the one whose root holds the most joints): the legs
    branch at the leg base; the spine at it or at a joint above it (the root; iClone's
    hip and pelvis).  A pair of IK control chains beside the real legs is a candidate
    too; the pose rules out what does not stand as a body (:func:`auto_joints`)."""
    def reach(x: int) -> float:
        return t.reach[x] + t.seg(x)

    found = []
    for v in range(len(t.joints)):
        if t.end[v]:
            continue
        for legs in sorted(t.pairs(v, 2), key=lambda pair: -reach(pair[0])):
            r, spines = v, []
            while r >= 0 and not spines:
                spines = [c for c in t.branches(r) if c not in legs and not _descendant(t, v, c)]
                r = r if spines else t.joints[r].parent
            for c in spines:
                for u in t.joints_of(t.chain(c)):
                    arms = sorted(t.pairs(u, 2), key=lambda pair: -reach(pair[0]))
                    necks = [n for n in t.branches(u) if arms and n not in arms[0]]
                    if arms and necks:
                        found.append((r, v, legs, c, u, arms[0], max(necks, key=reach)))
                        break
    if not found:
        raise NotHumanoid("not a humanoid: no joint where two leg chains and a spine meet, "
                          "the spine reaching two arm chains and a neck")
    return sorted(found, key=lambda body: -t.size[body[0]])


def _descendant(t: _Tree, node: int, of: int) -> bool:
    while node >= 0:
        if node == of:
            return True
        node = t.joints[node].parent
    return False


def _thigh(t: _Tree, chain: list[int], h: np.ndarray, up: np.ndarray) -> int | None:
    """Where along a leg ``chain`` (its points ``h`` above its end) the thigh starts in this pose:
    the first joint from which it goes down steeply (``None``: no part of it does)."""
    return next((k for k in range(len(chain) - 1)
                 if (d := t.p[chain[k + 1]] - t.p[chain[k]]) @ -up >= STEEP * max(np.linalg.norm(d), 1e-12)
                 and np.linalg.norm(d) > 0.2 * h[k]), None)


def _ankle(t: _Tree, chain: list[int], h: np.ndarray, hip: int) -> int:
    """Where along a leg ``chain`` (its points ``h`` above its end) whose thigh starts at ``hip``
    the ankle is: the first joint below a fifth of the hip's height."""
    ankle = next((k for k in range(hip + 2, len(chain)) if h[k] < ANKLE * h[hip]), None)
    if ankle is None or t.end[chain[ankle]]:
        last = max(k for k in range(len(chain)) if not t.end[chain[k]])
        # a leg of thigh and shin only (its foot an IK bone elsewhere): the ankle is where the shin ends
        ankle = last if last >= hip + 2 or len(chain) <= hip + 2 or t.joints[chain[-1]].end_site else len(chain) - 1
    return ankle


def _legs(t: _Tree, v: int, legs: tuple[int, int], up: np.ndarray) -> list[dict[str, int]]:
    """Both legs (:func:`_leg`).  Two chains of as many joints are a pair, joint for joint, so
    the thigh starts and the ankle is at the same place along both: the first place either leg
    shows it (a thigh swung forward in a stride or a kick does not go down steeply, and a
    raised foot is not low: read alone, that leg's thigh would start at its knee)."""
    chains = [t.chain(x) for x in legs]
    heights = [(t.p[c] - t.p[c[-1]]) @ up for c in chains]
    paired = len(chains[0]) == len(chains[1])
    hips = [_thigh(t, c, h, up) for c, h in zip(chains, heights)]
    if paired and any(k is not None for k in hips):
        hips = [min(k for k in hips if k is not None)] * 2
    if None in hips:
        raise NotHumanoid("not a humanoid in this pose: no leg goes down from the hips")
    ankles = [_ankle(t, c, h, k) for c, h, k in zip(chains, heights, hips)]
    if paired:
        ankles = [min(ankles)] * 2
    if any(a < k + 2 for k, a in zip(hips, ankles)):
        raise NotHumanoid("not a humanoid: a leg chain has fewer than 3 joints")
    return [_leg(t, v, c, k, a) for c, k, a in zip(chains, hips, ankles)]


def _leg(t: _Tree, v: int, chain: list[int], hip: int, ankle: int) -> dict[str, int]:
    """The canonical joints of one leg: thigh, knee, ankle, hip joint, toes and the chain's end."""
    half = t.arc(chain, hip, ankle) / 2
    knee = min(range(hip + 1, ankle), key=lambda k: abs(t.arc(chain, hip, k) - half))
    out = {"femur": chain[hip], "tibia": chain[knee], "foot": chain[ankle],
           "hipjoint": chain[0] if hip > 0 and np.linalg.norm(t.p[chain[0]] - t.p[v]) < 1e-6 * t.scale else v}
    if ankle + 1 < len(chain) and not t.end[chain[ankle + 1]]:
        out["toes"] = toes = chain[ankle + 1]
        kids = [c for c in t.children[toes] if not t.end[c] and t.seg(c) > 0]
        if len(kids) >= 2:  # a toe base with a chain per toe (iClone): the toes bone ends at the middle toe
            ahead = sum((t.p[c] - t.p[toes]) / t.seg(c) for c in kids)
            out["_toes_end"] = max(kids, key=lambda c: (t.p[c] - t.p[toes]) @ ahead / t.seg(c))
    out["_end"] = chain[-1]
    return out


def _subtree(t: _Tree, i: int) -> list[int]:
    out, stack = [], [i]
    while stack:
        out.append(k := stack.pop())
        stack.extend(t.children[k])
    return out


def _fingers(t: _Tree, w: int) -> list[int]:
    """Children of ``w`` that start a finger chain (not twist bones lying on ``w``'s own bone:
    a helper of at most two joints whose points all lie on the bone from ``w`` to its main
    child, starting part-way along it, as Unreal's, or at ``w`` itself, as iClone's
    ``CC_Base_L_UpperarmTwist01`` with its ``Twist02`` halfway down the bone)."""
    main = t.main_child(w)
    out = []
    for c in t.children[w]:
        if t.end[c] or t.reach[c] + t.seg(c) < 0.01 * t.scale:
            continue  # an end, or a helper joint of no length
        if c != main and main >= 0:
            a, b = t.p[w], t.p[main]
            d = b - a
            length = float(np.linalg.norm(d))
            on = [float((t.p[k] - a) @ d / max(d @ d, 1e-12)) for k in _subtree(t, c)]
            near = all(np.linalg.norm(a + s * d - t.p[k]) < 0.02 * t.scale for s, k in zip(on, _subtree(t, c)))
            if (near and -0.01 < min(on) and max(on) < 0.95 and max(on) > 0.05 and t.size[c] <= 2
                    and t.reach[c] + t.seg(c) < 0.95 * length):
                continue  # a twist bone on the bone to the main child
        out.append(c)
    return out


def _arm(t: _Tree, u: int, child: int, leg_length: float) -> dict[str, int]:
    chain = t.chain(child)
    joints = [k for k in range(len(chain)) if not t.end[chain[k]]]
    w = next((k for k in joints[1:] if len(_fingers(t, chain[k])) >= 2), None)
    if w is None:  # no fingers: the first joint with an end beside its one finger, else the last joint
        w = next((k for k in joints[1:] if any(t.end[x] for x in t.children[chain[k]])), joints[-1])
    if w < 2:
        raise NotHumanoid("not a humanoid: an arm chain has fewer than 3 joints")
    elbow = min(range(1, w), key=lambda k: abs(t.arc(chain, k, w) - 0.3 * leg_length))
    fore = t.arc(chain, elbow, w)
    shoulder = min(range(0, elbow), key=lambda k: abs(t.arc(chain, k, elbow) - 1.15 * fore))
    out = {"clavicle": chain[0] if shoulder > 0 else u, "humerus": chain[shoulder], "radius": chain[elbow],
           "wrist": chain[w], "_end": chain[-1]}
    fingers = _fingers(t, chain[w])
    thumbs = [c for c in fingers if _THUMB.search(t.joints[c].name)]
    if not thumbs and len(fingers) >= 3:
        tip = lambda c: t.p[t.chain(c)[-1]] - t.p[chain[w]]  # noqa: E731
        unit = lambda x: x / max(np.linalg.norm(x), 1e-12)  # noqa: E731
        mean = unit(sum(unit(tip(c)) for c in fingers))
        thumbs = [min(fingers, key=lambda c: unit(tip(c)) @ mean)]  # the finger most off the others' line
    rest = [c for c in fingers if c not in thumbs[:1]]
    if thumbs:
        out["thumb"] = thumbs[0]
    if rest:
        main = max(rest, key=lambda c: t.reach[c] + t.seg(c))
        out["hand"] = main
        nxt = t.main_child(main)
        if nxt >= 0 and not t.end[nxt]:
            out["fingers"] = nxt
    return out


def _spine(t: _Tree, v: int, c: int, u: int, neck: int) -> dict[str, int]:
    path = []
    for k in t.chain(c):
        path.append(k)
        if k == u:
            break
    n = []
    for k in t.joints_of(t.chain(neck)):
        n.append(k)
        if sum(not t.end[x] for x in t.children[k]) >= 2:
            break  # the head, with eyes or a jaw below it
    while len(n) > 1 and t.seg(n[-1]) < 1e-6 * t.scale:
        n.pop()  # a helper where the head joint is (iClone's CC_Base_FacialBone): the head joint turns the head
    out = {"head": n[-1]}
    if len(n) == 1:  # no neck joint below the chest: the chest joint turns the neck
        out["lowerneck"] = out["upperneck"] = u
        path = path[:-1]
    else:
        out["lowerneck"], out["upperneck"] = n[0], n[(len(n) - 1) // 2]
    k = len(path)
    if k >= 3:
        out.update(lowerback=path[0], upperback=path[(k - 1) // 2], thorax=path[-1])
    elif k == 2:
        out.update(lowerback=v, upperback=path[0], thorax=path[1])
    else:
        out.update(lowerback=v, upperback=v, thorax=path[0] if path else v)
    return out


def facing_cues(up: np.ndarray, legs: list[tuple], bend_min: float, cue_min: float) -> list[np.ndarray]:
    """The forward directions (unit, orthogonal to the unit ``up``) a pair of legs gives, each
    ``(hip, knee, ankle, toe)`` points (``toe`` ``None``: none): where the feet point (ankle to
    toe), and where the knees bend (a knee off the line from its hip to its ankle, counted
    where it is off by over ``bend_min``); a cue shorter than ``cue_min`` says nothing."""
    def flat(v: np.ndarray) -> np.ndarray:
        return v - (v @ up) * up

    feet = sum((toe - ankle for _, _, ankle, toe in legs if toe is not None), np.zeros(3))
    bend = np.zeros(3)
    for hip, knee, ankle, _ in legs:
        line = ankle - hip
        off = knee - hip - line * ((knee - hip) @ line) / max(line @ line, 1e-12)
        if np.linalg.norm(off) > bend_min:
            bend += off
    cues = [flat(feet), flat(bend)]
    return [v / np.linalg.norm(v) for v in cues if np.linalg.norm(v) > cue_min]


def _facing(t: _Tree, legs: list[dict[str, int]], up: np.ndarray) -> np.ndarray:
    """The forward direction (unit, orthogonal to ``up``; 0 if the body does not say), from
    :func:`facing_cues` (knees off their line by over 2 % of the figure's size);
    :class:`NotHumanoid` when the feet and the knees disagree (a rig whose feet point
    backwards is no humanoid to guess the sides of)."""
    cues = facing_cues(up, [tuple(t.p[leg[k]] for k in ("femur", "tibia", "foot", "_end")) for leg in legs],
                       0.02 * t.scale, 1e-3 * t.scale)
    if len(cues) == 2 and cues[0] @ cues[1] < 0:
        raise NotHumanoid("cannot tell the left from the right: the feet point one way and the knees bend the other")
    return cues[0] if cues else np.zeros(3)


def _order(t: _Tree, at: tuple[int, int], left: np.ndarray, what: str) -> tuple[int, int]:
    """``(0, 1)`` when node ``at[0]`` is on the left, ``(1, 0)`` when ``at[1]`` is: by
    the pose when ``left`` decides, else by the names."""
    gap = (t.p[at[0]] - t.p[at[1]]) @ left
    if abs(gap) > 1e-3 * t.scale:
        return (0, 1) if gap > 0 else (1, 0)
    hints = (_side_hint(t.joints[at[0]].name), _side_hint(t.joints[at[1]].name))
    if hints == ("l", "r"):
        return 0, 1
    if hints == ("r", "l"):
        return 1, 0
    raise NotHumanoid(f"cannot tell the left {what} from the right (no facing direction and no L/R in the names)")


def auto_joints(skeleton: "BVHSkeleton", poses: list[np.ndarray]) -> tuple[dict[str, str], dict[str, str]]:
    """Canonical bone (and ``root``) → joint name, and canonical bone → the
    joint it ends at where the default end rule would not find it (a toe base
    with several toes: the middle one): the body found in the first of
    ``poses`` (the rest pose, then frames; each ``(n_nodes, 3)``), read in the
    first pose if the figure stands in it, else in each of the others in
    which it stands, the reading most of them give; :class:`NotHumanoid` else."""
    trees = [_Tree(skeleton, pose) for pose in poses]
    problem = None
    for body in _find_bodies(trees[0]):
        found: list[tuple[tuple, tuple]] = []
        for k, t in enumerate(trees):
            try:
                joints, ends = _assign(t, *body)
            except NotHumanoid as e:
                problem = problem or e
                continue
            found.append((tuple(joints.items()), tuple(ends.items())))
            if k == 0:
                break  # the first pose (the rest pose) reads the rig as it is, whatever the take
        if found:  # else the frames vote: one frame of a stride in flight or a turn can mislead
            joints, ends = max(found, key=found.count)  # the most frequent, the earliest of a tie
            name = lambda j: skeleton.joints[j].name  # noqa: E731
            return {b: name(j) for b, j in joints}, {b: name(j) for b, j in ends}
    raise problem


def _assign(t: _Tree, r: int, v: int, legs: tuple[int, int], c: int, u: int, arms: tuple[int, int],
            neck: int) -> tuple[dict[str, int], dict[str, int]]:
    ends = [t.chain(x)[-1] for x in legs]
    up = t.p[r] - (t.p[ends[0]] + t.p[ends[1]]) / 2
    height = float(np.linalg.norm(up))
    if height < 0.1 * t.scale:
        raise NotHumanoid("not a humanoid in this pose: the legs do not hang below the root")
    up = up / height
    spine = _spine(t, r, c, u, neck)
    head = t.p[spine["head"]] - t.p[r]
    if head @ up < 0.7 * np.linalg.norm(head):
        raise NotHumanoid("not a humanoid: the head is not above the hips (a quadruped?)")
    lowest = min((t.p[t.chain(x)[-1]] - t.p[r]) @ up for x in arms)
    if lowest < -0.8 * height:
        raise NotHumanoid("not a humanoid: the arms reach as low as the feet (a quadruped?)")
    leg = _legs(t, v, legs, up)
    forward = _facing(t, leg, up)
    left = np.cross(up, forward)
    first, second = _order(t, (leg[0]["femur"], leg[1]["femur"]), left, "leg")
    out, ends = {"root": r}, {}
    for side, k in (("l", first), ("r", second)):
        out.update({side + name: j for name, j in leg[k].items() if not name.startswith("_")})
        if "_toes_end" in leg[k]:
            ends[side + "toes"] = leg[k]["_toes_end"]
    leg_length = float(np.linalg.norm(t.p[leg[0]["femur"]] - t.p[leg[0]["tibia"]])
                       + np.linalg.norm(t.p[leg[0]["tibia"]] - t.p[leg[0]["foot"]]))
    arm = [_arm(t, u, x, leg_length) for x in arms]
    # the arms' sides from the hips' line (the legs' sides are known now), which a torso turned in a
    # stride or a throw keeps far better than the facing of a single frame does
    hips = t.p[out["lfemur"]] - t.p[out["rfemur"]]
    hips -= (hips @ up) * up
    lateral = hips / np.linalg.norm(hips) if np.linalg.norm(hips) > 1e-3 * t.scale else left
    first, second = _order(t, (arm[0]["humerus"], arm[1]["humerus"]), lateral, "arm")
    for side, k in (("l", first), ("r", second)):
        out.update({side + name: j for name, j in arm[k].items() if not name.startswith("_")})
    out.update(spine)
    assert set(out) <= {"root", *CANONICAL_BONES}
    return out, ends
