"""Xsens MVNX files: a streaming reader, a summary for ``hps inspect``, and a writer.

The format
----------
MVNX is the XML export of Xsens MVN, in the namespace ``http://www.xsens.com/mvn/mvnx``.
Versions 3 and 4 both exist in the field; they differ in small ways noted below::

    <mvnx version="4">
      <mvn version="2019.2.1" build="..."/>
      <comment>...</comment>
      <subject frameRate="60" segmentCount="23" configuration="FullBody" ...>   configuration: v4 only
        <segments>                                  the body model, in a fixed order
          <segment label="Pelvis" id="1">
            <points>
              <point label="jLeftHip"><pos_b>x y z</pos_b></point>          pos_s in v3
        <sensors><sensor label="Pelvis"/> ...
        <joints><joint label="jL5S1"><connector1>Pelvis/jL5S1</connector1><connector2>L5/jL5S1</connector2> ...
        <ergonomicJointAngles> ...                  v4
        <footContactDefinition> ...                 v4: LeftFoot_Heel, LeftFoot_Toe, RightFoot_Heel, RightFoot_Toe
        <frames segmentCount="23" sensorCount="17" jointCount="22">
          <frame type="npose" ...>                  calibration: identity | tpose | tpose-isb | npose
            <orientation>...</orientation><position>...</position>
          <frame time="0" index="0" tc="15:59:46:065" ms="1478188786272" type="normal">
            <orientation>w x y z  w x y z ...</orientation>     one element per channel, holding
            <position>x y z  x y z ...</position>              the values of every segment (sensor,
            ...                                                joint) in header order

Per-frame channels and their shapes after reading (T frames, S segments, N sensors, J joints,
E ergonomic joints, F foot contacts):

- segments: ``orientation`` (T, S, 4); ``position``, ``velocity``, ``acceleration``,
  ``angularVelocity``, ``angularAcceleration`` (T, S, 3);
- sensors: ``sensorOrientation`` (T, N, 4); ``sensorFreeAcceleration``, ``sensorAcceleration``,
  ``sensorAngularVelocity``, ``sensorMagneticField`` (T, N, 3);
- joints: ``jointAngle``, ``jointAngleXZY`` (T, J, 3), in degrees; ``jointAngleErgo``,
  ``jointAngleErgoXZY`` (T, E, 3);
- ``footContacts`` (T, F) bool (v4);
- anything else stays flat, (T, K): ``centerOfMass`` is 3 values, or 9 where MVN adds the
  centre of mass's velocity and acceleration.

Every value must be finite, and foot contacts 0 or 1.

Conventions
-----------
Values are returned as the file has them: no change of axes, no renormalisation. The Xsens
global frame is X forward, Y left, Z up, in metres. Quaternions are q0 q1 q2 q3 = w x y z and
turn a segment's (or sensor's) frame into the global one. Points are in their segment's frame.
Calibration frames hold only orientation and position.

Reading streams: :func:`read_mvnx` walks the file with ``lxml.etree.iterparse``, keeps each
frame's text as the frame ends and drops the frame from the tree, so memory holds the output
arrays and a block of frames, never the document. Every 1024 frames a channel's texts are
converted together by a few numpy passes (:func:`_parse_fixed_point`, exact for MVN's fixed
six decimals), or text by text with ``numpy.fromstring`` when laid out otherwise: no Python work
per value. Channels that are not asked for are skipped without converting their text.

Bad input of any kind raises :class:`~hps_core.errors.InputError` with source
``"{path}:{line}"`` and a problem naming the element and the frame, never another exception.
A file with calibration frames and no motion frames is valid: it reads as T = 0.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO
from xml.sax.saxutils import escape

import numpy as np
from lxml import etree

from hps_core.atomic import atomic_path
from hps_core.errors import InputError, require_file

NAMESPACE = "http://www.xsens.com/mvn/mvnx"
_Q = "{" + NAMESPACE + "}"

CALIBRATION_TYPES = ("identity", "tpose", "tpose-isb", "npose")
FOOT_CONTACT_NAMES = ("LeftFoot_Heel", "LeftFoot_Toe", "RightFoot_Heel", "RightFoot_Toe")
LEG_SEGMENTS = (
    "RightUpperLeg",
    "RightLowerLeg",
    "RightFoot",
    "RightToe",
    "LeftUpperLeg",
    "LeftLowerLeg",
    "LeftFoot",
    "LeftToe",
)

# Channel -> (what its values are per, values per entity). Channels not listed are flat (T, K).
_ENTITY_CHANNELS: dict[str, tuple[str, int]] = {
    "orientation": ("segments", 4),
    "position": ("segments", 3),
    "velocity": ("segments", 3),
    "acceleration": ("segments", 3),
    "angularVelocity": ("segments", 3),
    "angularAcceleration": ("segments", 3),
    "footContacts": ("foot contacts", 1),
    "sensorFreeAcceleration": ("sensors", 3),
    "sensorAcceleration": ("sensors", 3),
    "sensorAngularVelocity": ("sensors", 3),
    "sensorMagneticField": ("sensors", 3),
    "sensorOrientation": ("sensors", 4),
    "jointAngle": ("joints", 3),
    "jointAngleXZY": ("joints", 3),
    "jointAngleErgo": ("ergonomic joints", 3),
    "jointAngleErgoXZY": ("ergonomic joints", 3),
}
# The order in which MVN writes a frame's channels; the writer follows it.
CHANNEL_ORDER = tuple(_ENTITY_CHANNELS) + ("centerOfMass",)

# The connectors of the 22 joints of MVN's full-body model: joint -> (parent, child) segment.
# The writer falls back on these for a recording that carries no connectors of its own.
STANDARD_JOINTS: dict[str, tuple[str, str]] = {
    "jL5S1": ("Pelvis", "L5"),
    "jL4L3": ("L5", "L3"),
    "jL1T12": ("L3", "T12"),
    "jT9T8": ("T12", "T8"),
    "jT1C7": ("T8", "Neck"),
    "jC1Head": ("Neck", "Head"),
    **{
        f"j{side}{name}": pair
        for side in ("Right", "Left")
        for name, pair in (
            ("C7Shoulder", ("T8", f"{side}Shoulder")),
            ("Shoulder", (f"{side}Shoulder", f"{side}UpperArm")),
            ("Elbow", (f"{side}UpperArm", f"{side}ForeArm")),
            ("Wrist", (f"{side}ForeArm", f"{side}Hand")),
        )
    },
    **{
        f"j{side}{name}": pair
        for side in ("Right", "Left")
        for name, pair in (
            ("Hip", ("Pelvis", f"{side}UpperLeg")),
            ("Knee", (f"{side}UpperLeg", f"{side}LowerLeg")),
            ("Ankle", (f"{side}LowerLeg", f"{side}Foot")),
            ("BallFoot", (f"{side}Foot", f"{side}Toe")),
        )
    },
}

# The index of each calibration frame in a version 3 file (an N-pose takes the identity's place).
_CALIBRATION_INDEX = {"identity": -3, "npose": -3, "tpose": -2, "tpose-isb": -1}
# Frames are gathered in blocks of this many before they are stacked into one array, so that a
# long recording holds a few large arrays rather than one small array per frame.
_CHUNK = 1024
_INT64 = 2**63
_NO_VALUES = np.zeros(0)
# The parser never fetches or expands anything the file points at.
_PARSER_OPTIONS = dict(resolve_entities=False, no_network=True, load_dtd=False, remove_comments=True, remove_pis=True)
_XML_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_.-]*")
# A token as numpy.fromstring sees one: Python's str.split also splits on other Unicode spaces.
_TOKEN = re.compile(r"[^ \t\n\r\v\f]+")


@dataclass
class MvnxPose:
    """One calibration frame: ``orientation`` (S, 4) w, x, y, z and ``position`` (S, 3) metres."""

    type: str
    orientation: np.ndarray
    position: np.ndarray


@dataclass
class MvnxRecording:
    """An MVNX file's body model, calibration frames and motion frames.

    ``points``: segment -> point label -> (3,) in the segment frame. ``time_ms`` (T,) float64,
    ``timecode`` (T,) str and ``index`` (T,) int64 are the normal frames' ``time``, ``tc`` and
    ``index`` attributes. ``channels``: name -> array, shapes as in the module docstring.

    The fields after ``channels`` keep what a faithful rewrite needs: ``available_channels``
    (every channel of the first motion frame, read or not, in file order), ``ms`` (T,) int64
    (the frames' ``ms`` attribute, the wall-clock time in ms since the epoch, or None when a
    frame lacks it), the file's comment and MVN build, the subject's raw attributes, joint
    connectors (joint -> ("Seg/point", "Seg/point")), ergonomic joints (label, parent segment,
    child segment) and foot-contact names.
    """

    path: Path
    version: str
    mvn_version: str
    configuration: str
    frame_rate: float
    segment_names: list[str]
    sensor_names: list[str]
    joint_names: list[str]
    points: dict[str, dict[str, np.ndarray]]
    calibration: dict[str, MvnxPose]
    time_ms: np.ndarray
    timecode: list[str]
    index: np.ndarray
    channels: dict[str, np.ndarray]
    available_channels: list[str] = field(default_factory=list)
    ms: np.ndarray | None = None
    comment: str = ""
    mvn_build: str = ""
    subject_attributes: dict[str, str] = field(default_factory=dict)
    joint_connectors: dict[str, tuple[str, str]] = field(default_factory=dict)
    ergonomic_joints: list[tuple[str, str, str]] = field(default_factory=list)
    foot_contact_names: list[str] = field(default_factory=lambda: list(FOOT_CONTACT_NAMES))

    @property
    def num_frames(self) -> int:
        return int(len(self.time_ms))

    def segment(self, name: str) -> int:
        """The index of segment ``name``; InputError when the recording has no such segment."""
        try:
            return self.segment_names.index(name)
        except ValueError:
            raise InputError(
                self.path, f"has no segment {name!r} (segments: {', '.join(self.segment_names)})"
            ) from None

    def entity_counts(self) -> dict[str, int]:
        """How many segments, sensors, joints, ergonomic joints and foot contacts the header lists."""
        return {
            "segments": len(self.segment_names),
            "sensors": len(self.sensor_names),
            "joints": len(self.joint_names),
            "ergonomic joints": len(self.ergonomic_joints),
            "foot contacts": len(self.foot_contact_names),
        }


# ----------------------------------------------------------------------------------- reading


def channel_layout(name: str, counts: dict[str, int]) -> tuple[int, tuple[int, ...], str] | None:
    """How channel ``name`` is laid out, given the header's entity ``counts`` (see
    :meth:`MvnxRecording.entity_counts`): (values per frame, shape per frame, a note for errors
    such as "23 segments x 4"), or None for a flat channel whose width is whatever the file has.
    Ergonomic angles without definitions in the header are flat too."""
    group, width = _ENTITY_CHANNELS.get(name, (None, 0))
    if group is None or (group == "ergonomic joints" and counts[group] == 0):
        return None
    n = counts[group]
    if width == 1:
        return n, (n,), f"{n} {group}"
    return n * width, (n, width), f"{n} {group} x {width}"


def infer_configuration(segment_names: Iterable[str]) -> str:
    """MVN's name for a body model without a ``configuration`` attribute (v3 files)."""
    return "FullBody" if set(segment_names) & set(LEG_SEGMENTS) else "UpperBody"


@contextlib.contextmanager
def _strict_numbers() -> Iterator[None]:
    """Make ``numpy.fromstring`` raise on text that is not all numbers.

    By default it stops at the first bad token, returns what it read and only warns; raising
    keeps the hot path at one call per channel. (numpy announces that it will raise ValueError
    itself one day; both are caught.) The warning filter is process-wide while a file is read.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message="string or file could not be read", category=DeprecationWarning)
        yield


def _numbers(text: str | None) -> np.ndarray:
    """The numbers in ``text`` (K,) float64; ValueError when a token is not a number. Only
    inside :func:`_strict_numbers`."""
    if text is None:
        return _NO_VALUES
    try:
        values = np.fromstring(text, sep=" ")
    except (DeprecationWarning, ValueError):
        raise ValueError(text) from None
    if values.size == 1 and text.isspace():
        return _NO_VALUES  # numpy reads whitespace alone as [-1.0]
    return values


_FIXED_POINT_BYTES = np.zeros(256, dtype=bool)
_FIXED_POINT_BYTES[list(b"0123456789.- ")] = True


def _parse_fixed_point(texts: list[str], size: int) -> np.ndarray | None:
    """``texts`` (n,), each ``size`` numbers, as one (n, size) float64 array, in a few numpy
    passes over all of them together, for text laid out as MVN writes it: single spaces, no
    exponent, and every number with the same count of decimals. None for anything else (the
    caller then converts text by text and names what is wrong).

    Each number's digits make an exact integer ``m`` (at most 15 digits, so below 2**53), and
    ``m / 10**decimals`` is one correctly rounded division: bit for bit what strtod gives.
    """
    n = len(texts)
    total = n * size
    try:
        block = " ".join(texts).encode("ascii")
    except UnicodeEncodeError:
        return None
    raw = np.frombuffer(block, dtype=np.uint8)
    if total == 0 or not _FIXED_POINT_BYTES[raw].all():
        return None
    spaces = np.flatnonzero(raw == 32)
    if spaces.size != total - 1:  # also rules out leading, trailing and double spaces
        return None
    # Each text must hold exactly ``size`` numbers: every size-th space is a join between texts.
    joins = np.cumsum(np.fromiter(map(len, texts), dtype=np.int64, count=n) + 1)[:-1] - 1
    if not np.array_equal(spaces[size - 1 :: size], joins):
        return None
    starts = np.concatenate(([0], spaces + 1))
    ends = np.concatenate((spaces, [raw.size]))
    first = block[: ends[0]]
    if b"." not in first:
        return None
    decimals = len(first) - first.index(b".") - 1
    negative = raw[starts] == ord("-")
    points = ends - decimals - 1
    whole = points - starts - negative  # digits before the point
    if whole.min() < 1 or whole.max() + decimals > 15:
        return None
    # One point per number, in the same place, and minus signs only in front: the rest are digits.
    if (
        not (raw[points] == ord(".")).all()
        or np.count_nonzero(raw == ord(".")) != total
        or np.count_nonzero(raw == ord("-")) != np.count_nonzero(negative)
    ):
        return None
    mantissa = np.zeros(total)
    scale = 1.0
    for j in range(1, decimals + 1):
        mantissa += (raw[ends - j] - 48) * scale
        scale *= 10.0
    for j in range(1, int(whole.max()) + 1):
        digit = raw[np.maximum(points - j, 0)] - 48
        mantissa += np.where(whole >= j, digit, 0) * scale
        scale *= 10.0
    values = mantissa / 10.0**decimals
    np.negative(values, out=values, where=negative)
    return values.reshape(n, size)


def _first_non_number(text: str) -> str | None:
    for token in _TOKEN.findall(text):
        try:
            if _numbers(token).size == 1:
                continue
        except ValueError:
            pass
        return token
    return None


def _shown(token: str) -> str:
    return repr(token if len(token) <= 40 else token[:40] + "...")


def _local(tag: str) -> str:
    return tag[len(_Q) :] if tag.startswith(_Q) else tag


def _line(elem) -> str:
    return "?" if elem is None or elem.sourceline is None else str(elem.sourceline)


class _Column:
    """One channel's values, gathered frame by frame and converted every ``_CHUNK`` frames.

    ``size`` values per frame, reshaped to ``shape`` per frame at the end; ``note`` explains the
    size in errors, e.g. "23 segments x 4". ``texts``/``lines`` hold the current block's text and
    the lines of its elements; ``blocks`` the converted (n, size) arrays before it.
    """

    __slots__ = ("name", "size", "shape", "note", "boolean", "texts", "lines", "blocks")

    def __init__(self, name: str, size: int, shape: tuple[int, ...], note: str, boolean: bool):
        self.name, self.size, self.shape, self.note, self.boolean = name, size, shape, note, boolean
        self.texts: list[str] = []
        self.lines: list[int | None] = []
        self.blocks: list[np.ndarray] = []


class _Reader:
    """The state of one pass over one file. Header elements are handled as they end; frames
    are converted, checked and dropped as they end."""

    def __init__(self, path: Path, wanted: frozenset[str] | None):
        self.path = path
        self.wanted = wanted
        self.version = ""
        self.root_line = 1
        self.mvn_version = ""
        self.mvn_build = ""
        self.comment = ""
        self.subject: dict[str, str] | None = None
        self.frame_rate = 0.0
        self.segments: list[str] | None = None
        self.points: dict[str, dict[str, np.ndarray]] = {}
        self.sensors: list[str] = []
        self.joints: list[str] = []
        self.connectors: dict[str, tuple[str, str]] = {}
        self.ergonomic: list[tuple[str, str, str]] = []
        self.contacts: list[str] | None = None
        self.frames_seen = False
        self.calibration: dict[str, MvnxPose] = {}
        self.time: list[float] = []
        self.tc: list[str] = []
        self.index: list[int] = []
        self.ms: list[int | None] = []
        self.columns: dict[str, _Column] = {}  # by the element's full tag
        self.skipped: set[str] = set()  # full tags of channels not asked for
        self.available: list[str] = []
        self.block_start = 0  # the first frame of the columns' current block

    def fail(self, elem, problem: str):
        raise InputError(f"{self.path}:{_line(elem)}", problem)

    # -- header ---------------------------------------------------------------------------

    def mvn(self, elem) -> None:
        self.mvn_version = elem.get("version", "")
        self.mvn_build = elem.get("build", "")

    def top_comment(self, elem) -> None:
        parent = elem.getparent()
        if parent is not None and parent.getparent() is None:  # the file's, not the subject's
            self.comment = (elem.text or "").strip()

    def segments_element(self, elem) -> None:
        subject = elem.getparent()
        if subject is None or subject.tag != _Q + "subject":
            self.fail(elem, "<segments> is not inside <subject>")
        if self.segments is not None:
            self.fail(elem, "a second <segments>: files with several subjects are not supported")
        self.read_subject(subject)
        names: list[str] = []
        for seg in elem.iterchildren(_Q + "segment"):
            label = seg.get("label")
            if not label:
                self.fail(seg, "<segment> has no label")
            if label in self.points:
                self.fail(seg, f"segment {label!r} is listed twice")
            points: dict[str, np.ndarray] = {}
            for point in seg.iter(_Q + "point"):
                points.update([self.read_point(point, label)])
            names.append(label)
            self.points[label] = points
        if not names:
            self.fail(elem, "<segments> lists no segment")
        count = subject.get("segmentCount")
        if count is not None and count.strip() != str(len(names)):
            self.fail(subject, f"<subject> says segmentCount={count!r} but <segments> lists {len(names)}")
        self.segments = names

    def read_subject(self, subject) -> None:
        self.subject = {str(k): str(v) for k, v in subject.attrib.items()}
        rate = subject.get("frameRate")
        if rate is None:
            self.fail(subject, "<subject> has no frameRate attribute")
        try:
            self.frame_rate = float(rate)
        except ValueError:
            self.fail(subject, f"<subject> frameRate {_shown(rate)} is not a number")
        if not (math.isfinite(self.frame_rate) and self.frame_rate > 0):
            self.fail(subject, f"<subject> frameRate {_shown(rate)} is not a positive frame rate")

    def read_point(self, point, segment: str) -> tuple[str, np.ndarray]:
        label = point.get("label")
        if not label:
            self.fail(point, f"a <point> of segment {segment!r} has no label")
        pos = point.find(_Q + "pos_b")
        if pos is None:
            pos = point.find(_Q + "pos_s")
        if pos is None:
            self.fail(point, f"point {label!r} of segment {segment!r} has no <pos_b> or <pos_s>")
        values = self.header_numbers(pos, f"point {label!r} of segment {segment!r}", 3)
        return label, values

    def header_numbers(self, elem, what: str, size: int) -> np.ndarray:
        text = elem.text or ""
        try:
            values = _numbers(text)
        except ValueError:
            self.fail(elem, f"{what} has a value that is not a number: {_shown(_first_non_number(text) or text)}")
        if values.size != size:
            self.fail(elem, f"{what} has {values.size} values, expected {size}")
        if not np.isfinite(values).all():
            self.fail(elem, f"{what} has a value that is not finite")
        return values

    def labels(self, elem, child: str) -> list[tuple[str, object]]:
        """(label, element) of each ``child`` of ``elem``: labels present and unique."""
        if self.frames_seen:
            self.fail(elem, f"<{etree.QName(elem).localname}> comes after the frames")
        out, seen = [], set()
        for item in elem.iterchildren(_Q + child):
            label = item.get("label")
            if not label:
                self.fail(item, f"<{child}> has no label")
            if label in seen:
                self.fail(item, f"{child} {label!r} is listed twice")
            seen.add(label)
            out.append((label, item))
        return out

    def sensors_element(self, elem) -> None:
        self.sensors = [label for label, _ in self.labels(elem, "sensor")]

    def joints_element(self, elem) -> None:
        for label, joint in self.labels(elem, "joint"):
            self.joints.append(label)
            ends = [(joint.findtext(_Q + c) or "").strip() for c in ("connector1", "connector2")]
            if all(ends):
                self.connectors[label] = (ends[0], ends[1])

    def ergonomic_element(self, elem) -> None:
        self.ergonomic = [
            (label, item.get("parentSegment", ""), item.get("childSegment", ""))
            for label, item in self.labels(elem, "ergonomicJointAngle")
        ]

    def contacts_element(self, elem) -> None:
        self.contacts = [label for label, _ in self.labels(elem, "contactDefinition")]

    # -- frames ---------------------------------------------------------------------------

    def frame(self, frame) -> None:
        if not self.frames_seen:
            self.start_frames(frame)
        kind = frame.get("type")
        if kind is None:
            self.fail(frame, "<frame> has no type attribute")
        if kind == "normal":
            self.normal_frame(frame)
        else:
            self.calibration_frame(frame, kind)

    def start_frames(self, frame) -> None:
        if self.segments is None:
            self.fail(frame, "<frame> comes before <segments>: the body model must come first")
        self.frames_seen = True
        frames = frame.getparent()
        if frames is None or frames.tag != _Q + "frames":
            return
        for attr, names in (
            ("segmentCount", self.segments),
            ("sensorCount", self.sensors),
            ("jointCount", self.joints),
        ):
            count = frames.get(attr)
            if count is not None and count.strip() != str(len(names)):
                self.fail(frames, f"<frames> says {attr}={count!r} but the header lists {len(names)}")

    def calibration_frame(self, frame, kind: str) -> None:
        if kind in self.calibration:
            self.fail(frame, f"a second {kind} calibration frame")
        what = f"the {kind} calibration frame"
        segments = len(self.segments)
        poses = []
        for name, width in (("orientation", 4), ("position", 3)):
            elem = frame.find(_Q + name)
            if elem is None:
                self.fail(frame, f"{what} has no <{name}>")
            values = self.header_numbers(elem, f"<{name}> of {what}", segments * width)
            poses.append(values.reshape(segments, width))
        self.calibration[kind] = MvnxPose(kind, poses[0], poses[1])

    def normal_frame(self, frame) -> None:
        t = len(self.time)
        get = frame.get
        label = get("index")
        try:
            time = float(get("time"))
            index = int(label)
            ms = get("ms")
            ms = None if ms is None else int(ms)
        except (TypeError, ValueError):
            self.bad_attributes(frame)
        if not (-_INT64 <= index < _INT64 and (ms is None or -_INT64 <= ms < _INT64)):
            self.bad_attributes(frame)
        if t == 0:
            self.make_columns(frame)
        columns = self.columns
        skipped = self.skipped
        k = t - self.block_start
        found = 0
        for child in frame:
            tag = child.tag
            column = columns.get(tag)
            if column is None:
                if tag not in skipped:
                    self.unexpected_channel(frame, child)
                continue
            texts = column.texts
            if len(texts) != k:
                self.fail(child, f"frame index {label} has a second <{column.name}>")
            texts.append(child.text or "")  # converted with the rest of its block
            column.lines.append(child.sourceline)
            found += 1
        if found != len(columns):
            missing = [c.name for c in columns.values() if len(c.texts) == k]
            self.fail(frame, f"frame index {label} has no <{missing[0]}>, which the first frame has")
        self.time.append(time)
        self.index.append(index)
        self.tc.append(get("tc") or "")
        self.ms.append(ms)
        if k + 1 == _CHUNK:
            self.stack_blocks()

    def bad_attributes(self, frame):
        for attr, parse in (("time", float), ("index", int), ("ms", int)):
            value = frame.get(attr)
            if value is None and attr == "ms":
                continue
            if value is None:
                self.fail(frame, f'<frame type="normal"> has no {attr} attribute')
            try:
                number = parse(value)
            except ValueError:
                kind = "a number" if parse is float else "an integer"
                self.fail(frame, f"<frame> {attr} {_shown(value)} is not {kind}")
            if isinstance(number, int) and not -_INT64 <= number < _INT64:
                self.fail(frame, f"<frame> {attr} {_shown(value)} is out of range")
        self.fail(frame, "<frame> has bad attributes")  # not reached: one of the above fails

    def make_columns(self, frame) -> None:
        counts = {
            "segments": len(self.segments),
            "sensors": len(self.sensors),
            "joints": len(self.joints),
            "ergonomic joints": len(self.ergonomic),
            "foot contacts": len(self.contacts) if self.contacts else len(FOOT_CONTACT_NAMES),
        }
        for child in frame:
            tag = child.tag
            if not isinstance(tag, str):
                continue  # an unexpanded entity: not a channel
            name = _local(tag)
            if name in self.available:
                continue  # a repeat: the frame loop reports it
            self.available.append(name)
            if self.wanted is not None and name not in self.wanted:
                self.skipped.add(tag)
                continue
            layout = channel_layout(name, counts)
            if layout is None:
                try:
                    width = _numbers(child.text).size
                except ValueError:
                    self.bad_values(name, child.text or "", child.sourceline, frame.get("index"), None)
                layout = (width, (width,), "as in the first frame")
            self.columns[tag] = _Column(name, *layout, boolean=name == "footContacts")

    def unexpected_channel(self, frame, child) -> None:
        tag = child.tag
        if not isinstance(tag, str):
            return
        name = _local(tag)
        if self.wanted is not None and name not in self.wanted:
            self.skipped.add(tag)
            return
        if name in self.available:  # asked for and in the first frame: only a repeat lands here
            self.fail(child, f"frame index {frame.get('index')} has a second <{name}>")
        self.fail(child, f"frame index {frame.get('index')} has <{name}>, which the first frame lacks")

    def bad_values(self, name: str, text: str, line: int | None, label, column: _Column | None):
        """Raise the error for a channel's ``text`` that is not ``column.size`` numbers."""
        source = f"{self.path}:{line or '?'}"
        bad = _first_non_number(text)
        count = len(_TOKEN.findall(text))
        if bad is not None or column is None or count == column.size:
            shown = f": {_shown(bad)}" if bad is not None else ""
            raise InputError(source, f"<{name}> of frame index {label} has a value that is not a number{shown}")
        raise InputError(
            source, f"<{name}> of frame index {label} has {count} values, expected {column.size} ({column.note})"
        )

    def convert_slowly(self, column: _Column) -> np.ndarray:
        """The block text by text, for text that the fast path declined: any layout numpy reads,
        and a precise error for text that is not the right count of numbers."""
        rows = []
        for r, text in enumerate(column.texts):
            try:
                values = _numbers(text)
            except ValueError:
                values = None
            if values is None or values.size != column.size:
                self.bad_values(column.name, text, column.lines[r], self.index[self.block_start + r], column)
            rows.append(values)
        return np.stack(rows)

    def stack_blocks(self) -> None:
        """Convert each column's current block of texts into one array, checking it on the way."""
        for column in self.columns.values():
            if not column.texts:
                continue
            block = _parse_fixed_point(column.texts, column.size)
            if block is None:
                block = self.convert_slowly(column)
            ok = (block == 0) | (block == 1) if column.boolean else np.isfinite(block)
            if not ok.all():
                r, v = (int(i) for i in np.argwhere(~ok)[0])
                frame = self.index[self.block_start + r]
                kind = "0 or 1" if column.boolean else "finite"
                raise InputError(
                    f"{self.path}:{column.lines[r] or '?'}",
                    f"<{column.name}> of frame index {frame} value {v} is {float(block[r, v])!r}, not {kind}",
                )
            column.blocks.append(block.astype(bool) if column.boolean else block)
            column.texts, column.lines = [], []
        self.block_start = len(self.time)

    # -- the result -----------------------------------------------------------------------

    def result(self) -> MvnxRecording:
        if self.segments is None:
            raise InputError(f"{self.path}:{self.root_line}", "has no <subject> with <segments>")
        self.stack_blocks()
        frames = len(self.time)
        channels = {}
        for column in self.columns.values():
            out = np.empty((frames, column.size), dtype=bool if column.boolean else np.float64)
            start = 0
            while column.blocks:  # fill and free block by block: the peak is one block over the output
                block = column.blocks.pop(0)
                out[start : start + len(block)] = block
                start += len(block)
            channels[column.name] = out.reshape((frames,) + column.shape)
        subject = self.subject or {}
        return MvnxRecording(
            path=self.path,
            version=self.version,
            mvn_version=self.mvn_version,
            configuration=subject.get("configuration") or infer_configuration(self.segments),
            frame_rate=self.frame_rate,
            segment_names=self.segments,
            sensor_names=self.sensors,
            joint_names=self.joints,
            points=self.points,
            calibration=self.calibration,
            time_ms=np.array(self.time, dtype=np.float64),
            timecode=self.tc,
            index=np.array(self.index, dtype=np.int64),
            channels=channels,
            available_channels=self.available,
            ms=None if None in self.ms else np.array(self.ms, dtype=np.int64),
            comment=self.comment,
            mvn_build=self.mvn_build,
            subject_attributes=subject,
            joint_connectors=self.connectors,
            ergonomic_joints=self.ergonomic,
            foot_contact_names=self.contacts or list(FOOT_CONTACT_NAMES),
        )


@contextlib.contextmanager
def _xml_errors(path: Path) -> Iterator[None]:
    """Report the parser's errors (malformed or truncated XML) against the file and line."""
    try:
        yield
    except etree.XMLSyntaxError as exc:
        line = exc.lineno if exc.lineno else (exc.position[0] if exc.position else "?")
        message = " ".join(str(exc.msg).split())  # libxml2's messages may hold newlines
        raise InputError(f"{path}:{line}", f"is not well-formed XML (damaged or truncated?): {message}") from None
    except etree.LxmlError as exc:
        raise InputError(path, f"cannot be parsed as XML: {exc}") from None
    except OSError as exc:
        raise InputError(path, f"cannot be read: {exc.strerror or exc}") from None


def _root(path: Path, stream: IO[bytes]) -> tuple[str, dict[str, str], int]:
    """The root element's tag, attributes and line, from the first event of its own pass:
    a file that is not MVNX fails here before any of it is built into a tree."""
    for _, elem in etree.iterparse(stream, events=("start",), **_PARSER_OPTIONS):
        return elem.tag, dict(elem.attrib), elem.sourceline or 1
    raise InputError(path, "contains no XML element")


def read_mvnx(path: str | os.PathLike, channels: Iterable[str] | None = None) -> MvnxRecording:
    """Read an MVNX file (version 3 or 4) in one streaming pass.

    ``channels`` names the per-frame channels to read (e.g. ``("orientation", "position")``);
    None reads all of them. Channels asked for but absent from the file are simply not in the
    result; the others are skipped unconverted. Calibration frames always give orientation
    and position. Raises InputError for anything malformed.
    """
    if isinstance(channels, str):
        raise TypeError("channels must be a collection of channel names, not one string")
    path = Path(path)
    require_file(path)
    wanted = None if channels is None else frozenset(channels)
    reader = _Reader(path, wanted)
    handlers = {
        _Q + "mvn": reader.mvn,
        _Q + "comment": reader.top_comment,
        _Q + "segments": reader.segments_element,
        _Q + "sensors": reader.sensors_element,
        _Q + "joints": reader.joints_element,
        _Q + "ergonomicJointAngles": reader.ergonomic_element,
        _Q + "footContactDefinition": reader.contacts_element,
    }
    frame_tag = _Q + "frame"
    with _xml_errors(path), _strict_numbers():
        with open(path, "rb") as stream:
            tag, attrib, reader.root_line = _root(path, stream)
        if tag != _Q + "mvnx":
            local = etree.QName(tag).localname
            if local == "mvnx":
                found = etree.QName(tag).namespace
                raise InputError(
                    f"{path}:{reader.root_line}",
                    f"<mvnx> is not in the MVNX namespace {NAMESPACE} "
                    f"({'it has none' if found is None else f'it is in {found}'})",
                )
            raise InputError(f"{path}:{reader.root_line}", f"is not MVNX: the root element is <{local}>, not <mvnx>")
        reader.version = attrib.get("version", "")
        with open(path, "rb") as stream:
            events = etree.iterparse(stream, events=("end",), tag=[frame_tag, *handlers], **_PARSER_OPTIONS)
            for _, elem in events:
                if elem.tag == frame_tag:
                    reader.frame(elem)
                    # Drop the frame and the emptied ones before it: the tree stays a header.
                    elem.clear()
                    parent = elem.getparent()
                    if parent is not None:
                        while elem.getprevious() is not None:
                            del parent[0]
                else:
                    handlers[elem.tag](elem)
        return reader.result()


# ----------------------------------------------------------------------------------- summary


def summarize_mvnx(path: str | os.PathLike) -> dict:
    """The body model, timing and channels of an MVNX file, for ``hps inspect``. Streams the
    whole file without converting any channel."""
    rec = read_mvnx(path, channels=())
    return {
        "file": str(path),
        "format": "MVNX",
        "version": rec.version,
        "mvn_version": rec.mvn_version,
        "configuration": rec.configuration,
        "frame_rate": rec.frame_rate,
        "frames": rec.num_frames,
        "duration_s": rec.num_frames / rec.frame_rate,  # T samples cover T frame times
        "segments": len(rec.segment_names),
        "segment_names": list(rec.segment_names),
        "sensors": len(rec.sensor_names),
        "joints": len(rec.joint_names),
        "channels": list(rec.available_channels),
        "calibration": list(rec.calibration),
        "foot_contacts": "footContacts" in rec.available_channels,
    }


def format_mvnx_summary(summary: dict) -> str:
    names = summary["segment_names"]
    shown = ", ".join(names[:6]) + (", ..." if len(names) > 6 else "")
    mvn = f", MVN {summary['mvn_version']}" if summary["mvn_version"] else ""
    lines = [
        f"{summary['file']}",
        f"  format:        {summary['format']} version {summary['version'] or '?'}{mvn} ({summary['configuration']})",
        f"  frames:        {summary['frames']:,} at {summary['frame_rate']:g} Hz ({summary['duration_s']:.3f} s)",
        f"  segments:      {summary['segments']} ({shown})",
        f"  sensors:       {summary['sensors']}",
        f"  joints:        {summary['joints']}",
        f"  channels:      {', '.join(summary['channels']) or 'none'}",
        f"  calibration:   {', '.join(summary['calibration']) or 'none'}",
        f"  foot contacts: {'yes' if summary['foot_contacts'] else 'no'}",
    ]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------- writing


def _attr(value) -> str:
    return escape(str(value), {'"': "&quot;"})


def _number(value: float) -> str:
    """A float attribute as MVN writes it: an integer when it is one, else the shortest exact form."""
    value = float(value)
    return str(int(value)) if value.is_integer() else repr(value)


def _timecode(time_ms: float, frame_rate: float) -> str:
    """hh:mm:ss:ff from the start, ff the frame within the second (three digits above 100 Hz)."""
    ms = max(int(time_ms), 0)
    seconds, rest = divmod(ms, 1000)
    digits = 3 if frame_rate > 100 else 2
    # Rounded, because frame times are whole milliseconds cut down from k * 1000 / rate.
    frame = min(round(rest * frame_rate / 1000.0), math.ceil(frame_rate) - 1)
    return f"{seconds // 3600:02d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}:{frame:0{digits}d}"


def _check_writable(rec: MvnxRecording, names: list[str]) -> None:
    """Shapes that the file's header implies; ValueError (a caller's bug) when they disagree."""
    frames = rec.num_frames
    if len(rec.timecode) != frames or np.shape(rec.index) != (frames,):
        raise ValueError(f"time_ms, timecode and index must all have {frames} entries")
    if not np.issubdtype(np.asarray(rec.index).dtype, np.integer):
        raise ValueError("index must hold integers")
    if rec.ms is not None and np.shape(rec.ms) != (frames,):
        raise ValueError(f"ms must have {frames} entries")
    if not (math.isfinite(rec.frame_rate) and rec.frame_rate > 0):
        raise ValueError(f"frame rate {rec.frame_rate!r} is not positive")
    if not np.isfinite(rec.time_ms).all():
        raise ValueError("time_ms must be finite")
    segments = len(rec.segment_names)
    counts = rec.entity_counts()
    for pose in rec.calibration.values():
        if np.shape(pose.orientation) != (segments, 4) or np.shape(pose.position) != (segments, 3):
            raise ValueError(f"calibration {pose.type!r} must be ({segments}, 4) and ({segments}, 3)")
    for name in names:
        if not _XML_NAME.fullmatch(name):
            raise ValueError(f"channel name {name!r} is not an XML element name")
        shape = np.shape(rec.channels[name])
        layout = channel_layout(name, counts)
        if layout is None:
            ok = len(shape) == 2 and shape[0] == frames
            want = f"({frames}, K)"
        else:
            ok, want = shape == (frames,) + layout[1], str((frames,) + layout[1])
        if not ok:
            raise ValueError(f"channel {name!r} has shape {shape}, expected {want}")
        if not np.isfinite(rec.channels[name]).all():  # the reader would refuse the file
            raise ValueError(f"channel {name!r} has values that are not finite")


def _header(rec: MvnxRecording, version: str, names: list[str]) -> str:
    point_tag = "pos_b" if version == "4" else "pos_s"
    # Only plain attribute names survive (a namespaced one read back as "{uri}name" would not).
    subject = {k: v for k, v in rec.subject_attributes.items() if _XML_NAME.fullmatch(k)}
    subject.update(frameRate=_number(rec.frame_rate), segmentCount=str(len(rec.segment_names)))
    subject.pop("configuration", None)
    configuration = rec.configuration or infer_configuration(rec.segment_names)
    # MVN wrote no configuration before version 4; keep one that the segments would not tell.
    if version == "4" or configuration != infer_configuration(rec.segment_names):
        subject["configuration"] = configuration
    # MVN's attribute order first, then anything else the recording carried.
    order = [
        "label",
        "torsoColor",
        "frameRate",
        "segmentCount",
        "recDate",
        "recDateMSecsSinceEpoch",
        "originalFilename",
        "configuration",
        "userScenario",
        "processingQuality",
    ]
    keys = [k for k in order if k in subject] + [k for k in subject if k not in order]
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>\n',
        f'<mvnx xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xmlns="{NAMESPACE}" '
        f'xsi:schemaLocation="{NAMESPACE} {NAMESPACE}/schema.xsd" version="{version}">\n',
        f'    <mvn version="{_attr(rec.mvn_version)}" build="{_attr(rec.mvn_build or "hps_core.io.mvnx")}"/>\n',
        f"    <comment>{escape(rec.comment)}</comment>\n",
        "    <subject " + " ".join(f'{k}="{_attr(subject[k])}"' for k in keys) + ">\n",
        f"        <comment>{escape(rec.comment)}</comment>\n",
        "        <segments>\n",
    ]
    for i, seg in enumerate(rec.segment_names):
        out.append(f'            <segment label="{_attr(seg)}" id="{i + 1}">\n                <points>\n')
        for label, pos in rec.points.get(seg, {}).items():
            x, y, z = np.asarray(pos, dtype=np.float64).reshape(3).tolist()
            out.append(
                f'                    <point label="{_attr(label)}">\n'
                f"                        <{point_tag}>{x:.6f} {y:.6f} {z:.6f}</{point_tag}>\n"
                f"                    </point>\n"
            )
        out.append("                </points>\n            </segment>\n")
    out.append("        </segments>\n        <sensors>\n")
    out += [f'            <sensor label="{_attr(s)}"/>\n' for s in rec.sensor_names]
    out.append("        </sensors>\n        <joints>\n")
    for joint in rec.joint_names:
        ends = rec.joint_connectors.get(joint)
        if ends is None and joint in STANDARD_JOINTS:
            parent, child = STANDARD_JOINTS[joint]
            ends = (f"{parent}/{joint}", f"{child}/{joint}")
        out.append(f'            <joint label="{_attr(joint)}">\n')
        if ends is not None:
            out.append(
                f"                <connector1>{escape(ends[0])}</connector1>\n"
                f"                <connector2>{escape(ends[1])}</connector2>\n"
            )
        out.append("            </joint>\n")
    out.append("        </joints>\n")
    # Version 4 always has both lists (some readers find the frames by position in <subject>).
    if version == "4" or rec.ergonomic_joints:
        out.append("        <ergonomicJointAngles>\n")
        out += [
            f'            <ergonomicJointAngle label="{_attr(label)}" index="{i}" '
            f'parentSegment="{_attr(parent)}" childSegment="{_attr(child)}"/>\n'
            for i, (label, parent, child) in enumerate(rec.ergonomic_joints)
        ]
        out.append("        </ergonomicJointAngles>\n")
    if version == "4" or "footContacts" in names:
        out.append("        <footContactDefinition>\n")
        out += [
            f'            <contactDefinition label="{_attr(label)}" index="{i}"/>\n'
            for i, label in enumerate(rec.foot_contact_names)
        ]
        out.append("        </footContactDefinition>\n")
    out.append(
        f'        <frames segmentCount="{len(rec.segment_names)}" sensorCount="{len(rec.sensor_names)}" '
        f'jointCount="{len(rec.joint_names)}">\n'
    )
    return "".join(out)


def _calibration_frames(rec: MvnxRecording, version: str) -> str:
    out = []
    for i, pose in enumerate(rec.calibration.values()):
        # MVN numbers calibration frames below zero in v3 and leaves the index empty in v4.
        index = str(_CALIBRATION_INDEX.get(pose.type, i - len(rec.calibration))) if version == "3" else ""
        tc = "00:00:00:000" if version == "3" else "00:00:00:00"
        ori = " ".join(f"{v:.6f}" for v in np.asarray(pose.orientation, dtype=np.float64).ravel().tolist())
        pos = " ".join(f"{v:.6f}" for v in np.asarray(pose.position, dtype=np.float64).ravel().tolist())
        out.append(
            f'            <frame time="0" index="{index}" tc="{tc}" ms="0" type="{_attr(pose.type)}">\n'
            f"                <orientation>{ori}</orientation>\n"
            f"                <position>{pos}</position>\n"
            f"            </frame>\n"
        )
    return "".join(out)


def _frame_block(rec: MvnxRecording, names: list[str], start: int, stop: int, ms: np.ndarray) -> str:
    """Frames ``start:stop`` as text: one %-format per frame over all of its values."""
    n = stop - start
    parts, formats = [], []
    for name in names:
        values = np.asarray(rec.channels[name][start:stop]).reshape(n, -1)
        spec = "%d" if name == "footContacts" else "%.6f"
        formats.append(f"                <{name}>{' '.join([spec] * values.shape[1])}</{name}>\n")
        parts.append(values.astype(np.float64))
    body = "".join(formats)
    rows = np.concatenate(parts, axis=1).tolist() if parts else [[]] * n
    times = rec.time_ms[start:stop].tolist()
    indices = np.asarray(rec.index)[start:stop].tolist()
    stamps = ms[start:stop].tolist()
    out = []
    for i in range(n):
        tc = rec.timecode[start + i] or _timecode(times[i], rec.frame_rate)
        out.append(
            f'            <frame time="{_number(times[i])}" index="{indices[i]}" tc="{_attr(tc)}" '
            f'ms="{stamps[i]}" type="normal">\n'
        )
        out.append(body % tuple(rows[i]))
        out.append("            </frame>\n")
    return "".join(out)


def write_mvnx(path: str | os.PathLike, recording: MvnxRecording, version: str = "4") -> None:
    """Write ``recording`` as an MVNX file of ``version`` "3" or "4", atomically.

    The layout follows MVN's own export: the body model (points as ``pos_b`` in v4, ``pos_s``
    in v3), sensors, joints with connectors, then the calibration frames and the normal frames
    with every channel of ``recording.channels`` in MVN's channel order. Numbers are written
    with six decimals, as MVN does, so values with at most six decimals read back exactly.
    Empty timecodes are derived from ``time_ms``; without ``ms`` the frames' wall-clock stamps
    count from the subject's ``recDateMSecsSinceEpoch`` (0 when unknown).
    """
    version = str(version)
    if version not in ("3", "4"):
        raise ValueError(f"MVNX version must be '3' or '4', not {version!r}")
    rec = recording
    names = [n for n in CHANNEL_ORDER if n in rec.channels] + [n for n in rec.channels if n not in CHANNEL_ORDER]
    _check_writable(rec, names)
    if rec.ms is not None:
        ms = np.asarray(rec.ms, dtype=np.int64)
    else:
        try:
            start = int(rec.subject_attributes.get("recDateMSecsSinceEpoch", "0"))
        except ValueError:
            start = 0
        ms = start + np.floor(rec.time_ms).astype(np.int64)
    with atomic_path(Path(path)) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as out:
            out.write(_header(rec, version, names))
            out.write(_calibration_frames(rec, version))
            for start in range(0, rec.num_frames, _CHUNK):
                out.write(_frame_block(rec, names, start, min(start + _CHUNK, rec.num_frames), ms))
            out.write("        </frames>\n    </subject>\n</mvnx>\n")
