"""BVH motion capture files: forward kinematics from the hierarchy to joint positions.

Each joint's local transform is a translation (its OFFSET, plus any position channels) followed
by its rotation channels applied in the order listed (``Zrotation Xrotation Yrotation`` means
R = Rz · Rx · Ry), in degrees; world transforms compose from the root down.  Joint names are
mapped to ours by common conventions (CMU, Mixamo, MotionBuilder: ``RightUpLeg`` → ``r_hip``,
``RightLeg`` → ``r_knee``, ``RightArm`` → ``r_shoulder``...).  Units are detected from the
skeleton's size (BVH files come in cm, inches or m); BVH is Y up unless ``up=`` says otherwise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..model import JOINTS, Motion
from .axes import rotate_up, unit_scale
from .files import read_text

#: Our joint → BVH names tried in order (compared lower-case, with ``_``/``.``/prefixes removed).
NAME_MAP: dict[str, tuple[str, ...]] = {
    "head": ("head",),
    "chest": ("chest", "spine2", "upperchest", "spine1", "thorax", "spine3"),
    "pelvis": ("hips", "pelvis", "hip", "root"),
}
for _side, _word in (("r", "right"), ("l", "left")):
    NAME_MAP.update({
        f"{_side}_shoulder": (f"{_word}arm", f"{_word}uparm", f"{_word}upperarm", f"{_word}humerus"),
        f"{_side}_elbow": (f"{_word}forearm", f"{_word}lowarm", f"{_word}lowerarm", f"{_word}elbow"),
        f"{_side}_wrist": (f"{_word}hand", f"{_word}wrist"),
        f"{_side}_hand": (f"{_word}handmiddle1", f"{_word}fingerbase", f"{_word}handindex1", f"{_word}handend"),
        f"{_side}_hip": (f"{_word}upleg", f"{_word}thigh", f"{_word}upperleg", f"{_word}hip", f"{_word}femur"),
        f"{_side}_knee": (f"{_word}leg", f"{_word}shin", f"{_word}lowleg", f"{_word}lowerleg", f"{_word}knee",
                          f"{_word}tibia"),
        f"{_side}_ankle": (f"{_word}foot", f"{_word}ankle"),
        f"{_side}_toe": (f"{_word}toebase", f"{_word}toe", f"{_word}toes", f"{_word}footend"),
    })


def _canon(name: str) -> str:
    n = name.rsplit(":", 1)[-1].lower().replace("_", "").replace(".", "").replace(" ", "")
    for short, word in (("r", "right"), ("l", "left")):
        if n.startswith(short) and not n.startswith(word) and len(n) > 1 and n[1:2].isalpha() \
                and not n.startswith(("root", "leg", "low", "lower")):
            n = word + n[1:]
    return n


def _rot(axis: str, deg: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations about one axis."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    r = np.zeros(a.shape + (3, 3))
    i = "xyz".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    r[:, i, i] = 1.0
    r[:, j, j] = c
    r[:, k, k] = c
    r[:, k, j] = s
    r[:, j, k] = -s
    return r


def _parse(text: str, where: str):
    tokens = text.split()
    pos = 0

    def take() -> str:
        nonlocal pos
        if pos >= len(tokens):
            raise FormatError(f"cannot read '{where}': BVH file ends inside its hierarchy; the file is truncated")
        pos += 1
        return tokens[pos - 1]

    if take() != "HIERARCHY":
        raise FormatError(f"cannot read '{where}': not a BVH file (must start with HIERARCHY)")
    joints: list[dict] = []  # name, parent index, offset, channels (list of names)
    stack: list[int] = []
    tok = take()
    try:
        while tok != "MOTION":
            if tok in ("ROOT", "JOINT", "End"):
                name = take()
                if tok == "End":
                    name = joints[stack[-1]]["name"] + "_End"
                if take() != "{":
                    raise FormatError(f"cannot read '{where}': expected '{{' after {tok} {name}")
                joints.append({"name": name, "parent": stack[-1] if stack else -1, "offset": None,
                               "channels": []})
                stack.append(len(joints) - 1)
            elif tok == "OFFSET":
                joints[stack[-1]]["offset"] = np.array([float(take()) for _ in range(3)])
            elif tok == "CHANNELS":
                joints[stack[-1]]["channels"] = [take() for _ in range(int(take()))]
            elif tok == "}":
                stack.pop()
            else:
                raise FormatError(f"cannot read '{where}': unexpected '{tok}' in the BVH hierarchy")
            tok = take()
        if take() != "Frames:":
            raise FormatError(f"cannot read '{where}': BVH MOTION section needs 'Frames:'")
        n = int(take())
        if take() != "Frame" or take() != "Time:":
            raise FormatError(f"cannot read '{where}': BVH MOTION section needs 'Frame Time:'")
        dt = float(take())
        values = np.array(tokens[pos:], dtype=np.float64)
    except (ValueError, IndexError):
        raise FormatError(f"cannot read '{where}': malformed number or structure in the BVH file") from None
    if not joints or any(j["offset"] is None for j in joints):
        raise FormatError(f"cannot read '{where}': every BVH joint needs an OFFSET")
    width = sum(len(j["channels"]) for j in joints)
    if not dt > 0 or dt == float("inf"):
        raise FormatError(f"cannot read '{where}': BVH Frame Time {dt} is not a positive number of seconds")
    if n < 1 or values.size < n * width:
        raise FormatError(f"cannot read '{where}': BVH announces {n} frames of {width} values but holds "
                          f"{values.size} values; the file is truncated")
    return joints, values[: n * width].reshape(n, width), dt


def forward_kinematics(joints: list[dict], values: np.ndarray) -> np.ndarray:
    """(T, N, 3) world positions of every hierarchy joint (including end sites)."""
    t = values.shape[0]
    world_r = np.zeros((len(joints), t, 3, 3))
    world_p = np.zeros((len(joints), t, 3))
    col = 0
    for i, j in enumerate(joints):
        local_p = np.broadcast_to(j["offset"], (t, 3)).copy()
        local_r = np.broadcast_to(np.eye(3), (t, 3, 3)).copy()
        for ch in j["channels"]:
            v = values[:, col]
            col += 1
            kind = ch.lower()
            if kind.endswith("position"):
                local_p[:, "xyz".index(kind[0])] += v
            elif kind.endswith("rotation"):
                local_r = local_r @ _rot(kind[0], v)
        if j["parent"] < 0:
            world_r[i], world_p[i] = local_r, local_p
        else:
            pr, pp = world_r[j["parent"]], world_p[j["parent"]]
            world_r[i] = pr @ local_r
            world_p[i] = pp + np.einsum("tij,tj->ti", pr, local_p)
    return np.transpose(world_p, (1, 0, 2))


def read_bvh(path: Path, markerset: object = None, up: str | None = None) -> Motion:
    """A Motion of the joints whose BVH names we recognise (``markerset`` does not apply)."""
    p = Path(path)
    text = read_text(p, errors="replace")
    joints, values, dt = _parse(text, str(p))
    pos = forward_kinematics(joints, values)
    canon = {}
    for i, j in enumerate(joints):
        canon.setdefault(_canon(j["name"]), i)
    picked = {}
    for ours in JOINTS:
        for cand in NAME_MAP.get(ours, ()):
            if cand in canon and canon[cand] not in picked.values():
                picked[ours] = canon[cand]
                break
    if not picked:
        raise FormatError(f"cannot read '{p}': none of the BVH joint names is known "
                          f"({', '.join(j['name'] for j in joints[:6])}...); rename them (e.g. Hips, RightUpLeg)")
    names = [j for j in JOINTS if j in picked]
    out = pos[:, [picked[j] for j in names]]
    scale, units = unit_scale(None, out)
    out = rotate_up(out * scale, up)
    valid = np.isfinite(out).all(axis=2)
    times = np.arange(len(out)) * dt
    meta = {"format": "bvh", "source": str(p), "units": units, "up": "+Y" if up is None else up,
            "bvh_joints": {j: joints[picked[j]]["name"] for j in names}}
    return Motion(times=times, positions=out, valid=valid, joints=tuple(names), rate_hz=1.0 / dt, meta=meta)
