"""BVH motion files: read, write, and summarise for ``hps inspect``.

What is accepted:

- One or more ``ROOT`` hierarchies (each root gets parent -1), ``JOINT`` blocks
  nested to any depth and at most one ``End Site`` per joint. Keywords are
  matched case-insensitively; joint names keep their case and must be unique.
  A joint's name is the rest of its line (tokens joined by one space), without
  a trailing ``{``.
- ``OFFSET`` (3 finite numbers on its line) is required in every joint;
  ``CHANNELS n name...`` (all on one line) is optional, no channels meaning a
  fixed joint. Both must come before the joint's children, because the motion
  columns follow the order in which channels are declared and we keep them in
  joint order.
- Channels are any subset of ``Xposition Yposition Zposition Xrotation
  Yrotation Zrotation`` in any order, on any joint, without repeats.
- ``MOTION``, then ``Frames: N`` and ``Frame Time: t`` (t > 0) on their own
  lines, then exactly N non-blank lines of values, one frame per line. Frame
  numbers in errors are 0-based.

Conventions (the usual BVH ones):

- A joint's rotation is the product of its rotation channels in the order
  listed, angles in degrees, each about the parent-aligned axis of the joint
  so far (intrinsic): ``R = R_first @ R_second @ R_third``. For ``Zrotation
  Yrotation Xrotation`` that is ``Rz @ Ry @ Rx``, scipy's
  ``Rotation.from_euler("ZYX", angles, degrees=True)``.
- A joint's local translation is its ``OFFSET`` plus the values of any of its
  position channels (a zero for each one it lacks). Its global transform is
  ``R_g = R_g(parent) @ R``, ``p_g = p_g(parent) + R_g(parent) @ t``.
- Units are the file's own; nothing is scaled here.

Bad input of any kind raises InputError with source ``"{path}:{line}"`` and a
problem naming the element, never another exception.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hps_core.atomic import atomic_path
from hps_core.errors import InputError
from hps_core.io.text_table import format_rows, parse_rows, read_input_bytes

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
CHANNEL_NAMES = POSITION_CHANNELS + ROTATION_CHANNELS
_CHANNEL_BY_KEY = {name.lower(): name for name in CHANNEL_NAMES}
_AXIS = {"X": 0, "Y": 1, "Z": 2}

_FRAMES_RE = re.compile(r"^\s*frames\s*:\s*(\S*)\s*$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^\s*frame\s+time\s*:\s*(\S*)\s*$", re.IGNORECASE)


def axis_rotations(axis: int, degrees: np.ndarray) -> np.ndarray:
    """Right-handed rotation matrices about coordinate axis ``axis`` (0, 1, 2 for
    X, Y, Z) by ``degrees`` (...,): shape (..., 3, 3)."""
    a = np.deg2rad(np.asarray(degrees, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    i, j = [k for k in range(3) if k != axis]  # the plane the rotation turns: (Y,Z), (X,Z) or (X,Y)
    # About Y the cyclic order is Z -> X, so the sine signs flip relative to X and Z.
    sign = -1.0 if axis == 1 else 1.0
    m[..., axis, axis] = 1.0
    m[..., i, i] = c
    m[..., j, j] = c
    m[..., i, j] = -sign * s
    m[..., j, i] = sign * s
    return m


def _check_name(name: str) -> None:
    if not name or name != " ".join(name.split()) or name.split()[-1] == "{":
        raise ValueError(f"joint name {name!r} cannot be written to BVH (empty, odd whitespace or a trailing '{{')")


def _check_preorder(parents: np.ndarray) -> None:
    """BVH nests joints, so file order is a depth-first preorder: each joint's
    parent is the previous joint or one of its ancestors."""
    chain: list[int] = []  # ancestors of the previous joint, and itself
    for j, p in enumerate(parents.tolist()):
        if p == -1:
            chain = [j]
            continue
        if p not in chain:
            raise ValueError(
                f"joint {j}'s parent {p} is not the previous joint or one of its ancestors "
                "(BVH joints must be in depth-first order)"
            )
        chain = chain[: chain.index(p) + 1] + [j]


@dataclass
class BvhMotion:
    """A BVH hierarchy and its motion, with per-joint local transforms.

    ``frames`` is the source of truth; ``local_rotations`` and
    ``local_translations`` are derived from it by :meth:`from_frames`.
    """

    path: Path
    joint_names: list[str]  # (J,) in file order, end sites excluded
    parents: np.ndarray  # (J,) int64, -1 for roots
    offsets: np.ndarray  # (J, 3) rest offset from the parent, file units
    channels: list[list[str]]  # per joint, canonical channel names in file order
    end_sites: dict[int, np.ndarray]  # joint index -> (3,) End Site offset
    frame_time: float  # seconds
    frames: np.ndarray  # (T, C) raw motion values, C = total channels
    local_rotations: np.ndarray  # (T, J, 3, 3) rotation relative to the parent
    local_translations: np.ndarray  # (T, J, 3) offset + position channels

    @classmethod
    def from_frames(
        cls,
        joint_names,
        parents,
        offsets,
        channels,
        frames,
        frame_time: float,
        end_sites: dict[int, np.ndarray] | None = None,
        path: Path | str = "",
    ) -> BvhMotion:
        """Build a motion from a hierarchy and raw frame values (T, C), deriving
        the local transforms. Raises ValueError when the pieces disagree."""
        joint_names = [str(n) for n in joint_names]
        parents = np.asarray(parents, dtype=np.int64).reshape(-1)
        offsets = np.asarray(offsets, dtype=np.float64)
        channels = [list(c) for c in channels]
        J = len(joint_names)
        if parents.shape != (J,) or offsets.shape != (J, 3) or len(channels) != J:
            raise ValueError(
                f"{J} joint names but parents {parents.shape}, offsets {offsets.shape}, {len(channels)} channel lists"
            )
        if J == 0:
            raise ValueError("a BVH motion needs at least one joint")
        for name in joint_names:
            _check_name(name)
        if len(set(joint_names)) != J:
            raise ValueError("joint names must be unique")
        if ((parents < -1) | (parents >= np.arange(J))).any():
            raise ValueError("each parent must be -1 or an earlier joint")
        _check_preorder(parents)
        for name, chans in zip(joint_names, channels):
            if any(c not in CHANNEL_NAMES for c in chans) or len(set(chans)) != len(chans):
                raise ValueError(f"joint {name}: channels {chans} must be distinct names from {CHANNEL_NAMES}")
        end_sites = {int(j): np.asarray(v, dtype=np.float64).reshape(3) for j, v in (end_sites or {}).items()}
        if any(not 0 <= j < J for j in end_sites):
            raise ValueError("end_sites keys must be joint indices")
        if not np.isfinite(offsets).all() or not all(np.isfinite(v).all() for v in end_sites.values()):
            raise ValueError("offsets must be finite")
        frame_time = float(frame_time)
        if not (np.isfinite(frame_time) and frame_time > 0):
            raise ValueError(f"frame_time must be positive, got {frame_time}")
        C = sum(len(c) for c in channels)
        frames = np.asarray(frames, dtype=np.float64)
        if frames.ndim != 2 or frames.shape[1] != C:
            raise ValueError(f"frames must be (T, {C}), got {frames.shape}")
        if C == 0:
            raise ValueError("no joint has channels")
        if not np.isfinite(frames).all():
            raise ValueError("frames must be finite")

        T = len(frames)
        rotations = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
        translations = np.broadcast_to(offsets, (T, J, 3)).copy()
        start = 0
        for j, chans in enumerate(channels):
            for k, name in enumerate(chans):
                values = frames[:, start + k]
                if name in POSITION_CHANNELS:
                    translations[:, j, _AXIS[name[0]]] += values
                else:  # intrinsic: each later channel multiplies on the right
                    rotations[:, j] = rotations[:, j] @ axis_rotations(_AXIS[name[0]], values)
            start += len(chans)
        return cls(
            path=Path(path),
            joint_names=joint_names,
            parents=parents,
            offsets=offsets,
            channels=channels,
            end_sites=end_sites,
            frame_time=frame_time,
            frames=frames,
            local_rotations=rotations,
            local_translations=translations,
        )

    @property
    def frame_rate(self) -> float:
        return 1.0 / self.frame_time

    @property
    def num_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def rotation_order(self, joint: int) -> str:
        """The joint's rotation axes in channel order, e.g. "ZYX" ("" when it has none)."""
        return "".join(c[0] for c in self.channels[joint] if c in ROTATION_CHANNELS)

    def global_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """Global rotations (T, J, 3, 3) and positions (T, J, 3), in file units."""
        T, J = self.num_frames, self.num_joints
        rot = np.empty((T, J, 3, 3))
        pos = np.empty((T, J, 3))
        for j, p in enumerate(self.parents.tolist()):  # parents precede children
            if p < 0:
                rot[:, j] = self.local_rotations[:, j]
                pos[:, j] = self.local_translations[:, j]
            else:
                rot[:, j] = rot[:, p] @ self.local_rotations[:, j]
                pos[:, j] = pos[:, p] + np.einsum("tab,tb->ta", rot[:, p], self.local_translations[:, j])
        return rot, pos

    def rest_positions(self) -> np.ndarray:
        """Global joint positions (J, 3) from the offsets alone: zero rotations
        and zero position channels."""
        pos = np.empty((self.num_joints, 3))
        for j, p in enumerate(self.parents.tolist()):
            pos[j] = self.offsets[j] if p < 0 else pos[p] + self.offsets[j]
        return pos


class _Lines:
    """Walks the hierarchy one token at a time, knowing each token's line."""

    def __init__(self, lines: list[bytes], path: Path):
        self.lines, self.path = lines, path
        self.index = 0  # next line to tokenize
        self.tokens: list[str] = []
        self.line = 0  # 1-based line of the tokens in self.tokens
        self.last_line = 1  # line of the last token handed out, for end-of-file errors

    def error(self, problem: str, line: int | None = None) -> InputError:
        return InputError(f"{self.path}:{line or self.line}", problem)

    def _fill(self) -> bool:
        while not self.tokens:
            if self.index >= len(self.lines):
                return False
            raw = self.lines[self.index]
            self.index += 1
            self.line = self.index
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                # Older exporters write joint names in Latin-1; any byte decodes.
                text = raw.decode("latin-1")
            if self.index == 1:
                text = text.lstrip("\ufeff")
            self.tokens = text.split()
        return True

    def next(self, inside: str) -> str:
        """The next token; end of file is an error naming the block it is in."""
        if not self._fill():
            raise self.error(f"unexpected end of file inside {inside}", self.last_line)
        self.last_line = self.line
        return self.tokens.pop(0)

    def rest_of_line(self) -> list[str]:
        rest, self.tokens = self.tokens, []
        return rest

    def at_end(self) -> bool:
        return not self._fill()


@dataclass
class _Joint:
    name: str
    parent: int
    offset: np.ndarray | None = None
    channels: list[str] | None = None
    end_site: np.ndarray | None = None
    has_children: bool = False


def _numbers(cur: _Lines, tokens: list[str], what: str) -> np.ndarray:
    if len(tokens) != 3:
        raise cur.error(f"{what} needs 3 numbers, found {len(tokens)}")
    try:
        values = np.array([float(t) for t in tokens])
    except ValueError:
        bad = next(t for t in tokens if not _is_float(t))
        raise cur.error(f"{what} has {bad!r}, not a number") from None
    if not np.isfinite(values).all():
        raise cur.error(f"{what} is not finite")
    return values


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _joint_name(cur: _Lines, keyword: str) -> str:
    """The name after ROOT/JOINT, then the opening brace (same line or next)."""
    rest = cur.rest_of_line()
    opened = bool(rest) and rest[-1] == "{"
    if opened:
        rest = rest[:-1]
    if not rest:
        raise cur.error(f"{keyword} without a name")
    name = " ".join(rest)
    if not opened:
        tok = cur.next(f"{keyword} {name}")
        if tok != "{":
            raise cur.error(f"expected '{{' after {keyword} {name}, found {tok!r}")
    return name


def _parse_hierarchy(cur: _Lines) -> list[_Joint]:
    if cur.at_end():
        raise InputError(cur.path, "file is empty")
    first = cur.next("the file")
    if first.upper() != "HIERARCHY":
        raise cur.error(f"expected HIERARCHY at the start, found {first!r}")
    joints: list[_Joint] = []
    names: dict[str, int] = {}
    stack: list[int] = []  # open joints, innermost last

    def open_joint(keyword: str, parent: int) -> None:
        line = cur.line  # the name's line; the brace may be on the next
        name = _joint_name(cur, keyword)
        if name in names:
            raise cur.error(f"duplicate joint name {name!r} (first at joint {names[name]})", line)
        if parent >= 0:
            joints[parent].has_children = True
        names[name] = len(joints)
        joints.append(_Joint(name=name, parent=parent))
        stack.append(len(joints) - 1)

    while True:
        if not stack:
            if cur.at_end():
                raise cur.error("unexpected end of file: no MOTION section", cur.last_line)
            tok = cur.next("HIERARCHY")
            key = tok.upper()
            if key == "ROOT":
                open_joint("ROOT", -1)
                continue
            if key == "MOTION":
                if cur.rest_of_line():
                    raise cur.error("MOTION must be alone on its line")
                break
            raise cur.error(f"expected ROOT or MOTION, found {tok!r}")

        joint = joints[stack[-1]]
        kind = "ROOT" if joint.parent < 0 else "JOINT"
        inside = f"{kind} {joint.name}"
        tok = cur.next(inside)
        key = tok.upper()
        if key == "OFFSET":
            if joint.offset is not None:
                raise cur.error(f"{inside} has a second OFFSET")
            if joint.has_children or joint.end_site is not None:
                raise cur.error(f"OFFSET of {inside} must come before its children")
            joint.offset = _numbers(cur, cur.rest_of_line(), f"OFFSET of {inside}")
        elif key == "CHANNELS":
            if joint.channels is not None:
                raise cur.error(f"{inside} has a second CHANNELS")
            if joint.has_children or joint.end_site is not None:
                raise cur.error(f"CHANNELS of {inside} must come before its children")
            rest = cur.rest_of_line()
            if not rest:
                raise cur.error(f"CHANNELS of {inside} has no count")
            try:
                n = int(rest[0])
            except ValueError:
                raise cur.error(f"CHANNELS of {inside} has count {rest[0]!r}, not a whole number") from None
            if n != len(rest) - 1:
                raise cur.error(f"CHANNELS of {inside} declares {n} channels but lists {len(rest) - 1}")
            chans = []
            for name in rest[1:]:
                canonical = _CHANNEL_BY_KEY.get(name.lower())
                if canonical is None:
                    raise cur.error(f"unknown channel {name!r} in {inside}")
                if canonical in chans:
                    raise cur.error(f"channel {canonical} appears twice in {inside}")
                chans.append(canonical)
            joint.channels = chans
        elif key == "JOINT":
            open_joint("JOINT", stack[-1])
        elif key == "END":
            site = cur.next(inside)
            if site.upper() != "SITE":
                raise cur.error(f"expected 'End Site' in {inside}, found 'End {site}'")
            if joint.end_site is not None:
                raise cur.error(f"{inside} has a second End Site")
            where = f"End Site of {inside}"
            rest = cur.rest_of_line()
            if rest not in ([], ["{"]):
                raise cur.error(f"unexpected {rest[0]!r} after End Site in {inside}")
            if not rest and (tok := cur.next(where)) != "{":
                raise cur.error(f"expected '{{' after End Site in {inside}, found {tok!r}")
            if (tok := cur.next(where)).upper() != "OFFSET":
                raise cur.error(f"expected OFFSET in {where}, found {tok!r}")
            joint.end_site = _numbers(cur, cur.rest_of_line(), f"OFFSET of {where}")
            if (tok := cur.next(where)) != "}":
                raise cur.error(f"expected '}}' to close {where}, found {tok!r}")
        elif tok == "}":
            if joint.offset is None:
                raise cur.error(f"{inside} has no OFFSET")
            stack.pop()
        else:
            raise cur.error(f"unexpected {tok!r} in {inside} (expected OFFSET, CHANNELS, JOINT, End Site or '}}')")

    if not joints:
        raise cur.error("HIERARCHY has no ROOT")
    return joints


def _header_value(lines: list[bytes], start: int, pattern: re.Pattern, label: str, path: Path) -> tuple[str, int]:
    """The value on the first non-blank line at or after ``start`` (0-based),
    which must match ``pattern``; returns it and the index of the next line."""
    i = start
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i == len(lines):
        raise InputError(f"{path}:{max(i, 1)}", f"unexpected end of file: expected '{label} ...' after MOTION")
    text = lines[i].decode("latin-1")
    match = pattern.match(text)
    if match is None or not match.group(1):
        raise InputError(f"{path}:{i + 1}", f"expected '{label} <value>', found {text.strip()[:60]!r}")
    return match.group(1), i + 1


def read_bvh(path: str | Path) -> BvhMotion:
    """Read a BVH file (see the module docstring for what is accepted)."""
    path = Path(path)
    raw = read_input_bytes(path)
    if not raw.strip():
        raise InputError(path, "file is empty")
    lines = raw.split(b"\n")
    cur = _Lines(lines, path)
    joints = _parse_hierarchy(cur)

    value, i = _header_value(lines, cur.index, _FRAMES_RE, "Frames:", path)
    frames_line = i
    try:
        declared = int(value)
    except ValueError:
        raise InputError(f"{path}:{i}", f"Frames: {value!r} is not a whole number") from None
    if declared < 0:
        raise InputError(f"{path}:{i}", f"Frames must not be negative, found {declared}")
    value, i = _header_value(lines, i, _FRAME_TIME_RE, "Frame Time:", path)
    try:
        frame_time = float(value)
    except ValueError:
        raise InputError(f"{path}:{i}", f"Frame Time {value!r} is not a number") from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise InputError(f"{path}:{i}", f"Frame Time must be positive, found {value}")

    channels = [j.channels or [] for j in joints]
    width = sum(len(c) for c in channels)
    if width == 0:
        raise InputError(path, "no joint has CHANNELS, so there is no motion")
    block = b"\n".join(lines[i:])
    values, rows = parse_rows(
        block, width, path, first_line=i + 1, row_name="frame", width_note=f" ({len(joints)} joints)"
    )
    if len(values) < declared:
        last = int(rows[-1]) if len(rows) else i
        raise InputError(
            f"{path}:{last}", f"file ends after {len(values)} of {declared} frames (Frames: on line {frames_line})"
        )
    if len(values) > declared:
        raise InputError(
            f"{path}:{rows[declared]}", f"more frame lines than the {declared} of Frames: (line {frames_line})"
        )
    return BvhMotion.from_frames(
        joint_names=[j.name for j in joints],
        parents=[j.parent for j in joints],
        offsets=np.stack([j.offset for j in joints]),
        channels=channels,
        frames=values,
        frame_time=frame_time,
        end_sites={k: j.end_site for k, j in enumerate(joints) if j.end_site is not None},
        path=path,
    )


def write_bvh(path: str | Path, motion: BvhMotion) -> None:
    """Write ``motion`` atomically. Numbers are written in their shortest exact
    form, so reading the file back gives the same float64 values. Only the
    hierarchy, ``frames`` and ``frame_time`` are written; the local transforms
    are derived from them on reading."""
    # Re-validate through from_frames: the dataclass may have been edited.
    m = BvhMotion.from_frames(
        motion.joint_names,
        motion.parents,
        motion.offsets,
        motion.channels,
        motion.frames,
        motion.frame_time,
        motion.end_sites,
        motion.path,
    )

    def num(v: np.ndarray) -> str:
        return " ".join(map(repr, np.asarray(v, dtype=np.float64).tolist()))

    out = ["HIERARCHY"]
    stack: list[int] = []

    def close() -> None:
        j = stack.pop()
        pad = "\t" * len(stack)
        if j in m.end_sites:
            out.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {num(m.end_sites[j])}", f"{pad}\t}}"])
        out.append(f"{pad}}}")

    for j, (name, p) in enumerate(zip(m.joint_names, m.parents.tolist())):
        while stack and stack[-1] != p:
            close()
        pad = "\t" * len(stack)
        out.append(f"{pad}{'ROOT' if p < 0 else 'JOINT'} {name}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {num(m.offsets[j])}")
        if m.channels[j]:
            out.append(f"{pad}\tCHANNELS {len(m.channels[j])} {' '.join(m.channels[j])}")
        stack.append(j)
    while stack:
        close()
    out += ["MOTION", f"Frames: {m.num_frames}", f"Frame Time: {m.frame_time!r}"]
    text = "\n".join(out) + "\n" + format_rows(m.frames)
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(text, encoding="utf-8")


def summarize_bvh(path: str | Path) -> dict:
    """The hierarchy and timing of a BVH file, for ``hps inspect``."""
    motion = read_bvh(path)
    orders = {motion.rotation_order(j) for j in range(motion.num_joints)} - {""}
    return {
        "file": str(path),
        "format": "BVH",
        "joints": motion.num_joints,
        "joint_names": list(motion.joint_names),
        "end_sites": len(motion.end_sites),
        "channels": int(motion.frames.shape[1]),
        "rotation_orders": sorted(orders),
        "frames": motion.num_frames,
        "frame_rate": motion.frame_rate,
        "duration_s": motion.num_frames * motion.frame_time,  # T samples cover T frame times
        "root_translation": any(
            c in POSITION_CHANNELS for j in np.flatnonzero(motion.parents < 0) for c in motion.channels[j]
        ),
    }


def format_bvh_summary(summary: dict) -> str:
    roots = "root translation" if summary["root_translation"] else "no root translation"
    orders = ", ".join(summary["rotation_orders"]) or "none"
    names = summary["joint_names"]
    shown = ", ".join(names[:6]) + (", ..." if len(names) > 6 else "")
    lines = [
        f"{summary['file']}",
        f"  format:   {summary['format']} ({summary['joints']} joints, {summary['end_sites']} end sites)",
        f"  joints:   {shown}",
        f"  channels: {summary['channels']} (rotation order {orders}; {roots})",
        f"  frames:   {summary['frames']:,} at {summary['frame_rate']:.3f} Hz ({summary['duration_s']:.3f} s)",
    ]
    return "\n".join(lines)
