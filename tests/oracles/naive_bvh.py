"""Slow, obvious reference implementations for BVH: a token-by-token reader
and per-frame forward kinematics, written from the format's description with
plain loops and no code shared with the package; and a Z-up copy of a take."""
from __future__ import annotations

import math

import numpy as np

from tests.oracles.naive import rot


def read(path) -> tuple[list[dict], list[list[float]], float]:
    """``(nodes, rows, frame_time)``: nodes in file order as dicts with
    ``name`` (End Sites ``<parent>:end``), ``parent`` (index, -1 for the
    root), ``offset``, ``channels``; every frame row as a list of floats."""
    with open(path, encoding="latin-1") as f:
        tokens = f.read().replace("{", " { ").replace("}", " } ").split()
    nodes: list[dict] = []
    i = tokens.index("HIERARCHY") + 1

    def node(i: int, parent: int) -> int:
        if tokens[i] == "End":
            name, i, end = nodes[parent]["name"] + ":end", i + 2, True
        else:
            name, i, end = tokens[i + 1], i + 2, False
        me = len(nodes)
        nodes.append({"name": name, "parent": parent, "offset": None, "channels": []})
        assert tokens[i] == "{"
        i += 1
        while tokens[i] != "}":
            if tokens[i] == "OFFSET":
                nodes[me]["offset"] = [float(t) for t in tokens[i + 1:i + 4]]
                i += 4
            elif tokens[i] == "CHANNELS":
                n = int(tokens[i + 1])
                nodes[me]["channels"] = tokens[i + 2:i + 2 + n]
                i += 2 + n
            else:
                assert not end and tokens[i] in ("JOINT", "End")
                i = node(i, me)
        return i + 1

    i = node(i, -1)
    assert tokens[i] == "MOTION" and tokens[i + 1] == "Frames:"
    n_frames = int(tokens[i + 2])
    assert tokens[i + 3] == "Frame" and tokens[i + 4] == "Time:"
    frame_time = float(tokens[i + 5])
    values = [float(t) for t in tokens[i + 6:]]
    width = sum(len(n["channels"]) for n in nodes)
    rows = [values[k * width:(k + 1) * width] for k in range(n_frames)]
    return nodes, rows, frame_time


def pose(nodes: list[dict], row: list[float]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """World rotation and point of every node in one frame: each node's
    rotation channels multiplied left to right in file order (degrees), its
    position channels replacing its offset's components."""
    G, P = [], []
    col = 0
    for n in nodes:
        r = np.eye(3)
        t = list(n["offset"])
        for ch in n["channels"]:
            value = row[col]
            col += 1
            if ch.endswith("position"):
                t["XYZ".index(ch[0])] = value
            else:
                r = r @ rot(ch[0], math.radians(value))
        if n["parent"] < 0:
            G.append(r)
            P.append(np.array(t))
        else:
            gp = G[n["parent"]]
            G.append(gp @ r)
            P.append(P[n["parent"]] + gp @ np.array(t))
    return G, P


def positions(nodes: list[dict], rows: list[list[float]]) -> np.ndarray:
    """Points of every node in every frame ``(n_frames, n_nodes, 3)``."""
    return np.array([pose(nodes, row)[1] for row in rows])


def z_up(text: str) -> str:
    """The same take under a new root turned +90° about x: y up becomes z up."""
    head, motion = text.split("MOTION")
    body = head.replace("HIERARCHY\n", "HIERARCHY\nROOT Zup\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Yrotation Xrotation\n", 1)
    body = body.replace("ROOT Hips", "JOINT Hips", 1) + "}\n"
    lines = motion.split("\n")
    return body + "MOTION" + "\n".join(lines[:3]) + "\n" + "\n".join("0 0 90 " + ln for ln in lines[3:] if ln.strip()) + "\n"
