"""What the run log's messages look like: JSON Schemas, epoch stamps, scene and event messages.

Foxglove recognises JSON messages by the *name* of their schema: ``foxglove.Log`` (the Log
panel) and ``foxglove.SceneUpdate`` (the 3D panel) are its well-known ones, with the field names
and enumerations of its published schemas (``timestamp`` as ``{sec, nsec}``, ``LineType``
``LINE_STRIP = 0``, ``LogLevel`` ``UNKNOWN = 0 ... FATAL = 5``).  The schemas below are written
here from those facts; they declare as *required* the fields this project always emits, so a
``jsonschema`` check of a logged message is a real check.  The project's own flat records (one
number per field, e.g. ``fourbar.RigMeasurement``) use :func:`record_schema`.

Messages are compact JSON (:func:`encode_json`): numpy values become numbers, NaN and
infinity ``null`` (JSON has no NaN).  Times are real epoch nanoseconds (a zero stamp breaks
Foxglove's time range): a :class:`RunClock` maps a run's ``t_s`` onto the wall-clock instant the
run started.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

_NS_PER_S = 1_000_000_000
# Stamps before this instant (2001-09-09, 1e18 ns) are taken for run-relative times, not epoch.
EPOCH_FLOOR_NS = 10**18


@dataclass(frozen=True)
class RunClock:
    """A run's time axis on the epoch: ``t_ns = start_ns + round(t_s * 1e9)``.

    Attributes
    ----------
    start_ns : int
        Epoch nanoseconds of the run's t = 0 (default: the wall clock when the clock is made).
    """

    start_ns: int = field(default_factory=time.time_ns)

    def __post_init__(self) -> None:
        if self.start_ns < EPOCH_FLOOR_NS:
            raise ValueError(f"start_ns: expected epoch nanoseconds (>= {EPOCH_FLOOR_NS}), "
                             f"got {self.start_ns}")

    def t_ns(self, t_s: float) -> int:
        """Epoch nanoseconds of run time ``t_s`` (s)."""
        return self.start_ns + round(t_s * _NS_PER_S)

    def t_s(self, t_ns: int) -> float:
        """Run time (s) of epoch stamp ``t_ns``."""
        return (t_ns - self.start_ns) / _NS_PER_S


def stamp(t_ns: int) -> dict[str, int]:
    """Foxglove ``time`` of epoch nanoseconds: ``{"sec": ..., "nsec": 0..999999999}``."""
    sec, nsec = divmod(int(t_ns), _NS_PER_S)
    return {"sec": sec, "nsec": nsec}


def _plain(obj: Any) -> Any:
    """JSON fallback for numpy values."""
    if isinstance(obj, np.ndarray | np.generic):
        return obj.tolist()
    raise TypeError(f"cannot log a {type(obj).__name__} as JSON")


def _finite(obj: Any) -> Any:
    """``obj`` with every NaN or infinity replaced by None (JSON has no NaN)."""
    if isinstance(obj, np.ndarray | np.generic):
        obj = obj.tolist()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def encode_json(message: Mapping[str, Any]) -> bytes:
    """Compact JSON bytes of a message; NaN and infinities become ``null``."""
    try:
        text = json.dumps(message, separators=(",", ":"), allow_nan=False, default=_plain)
    except ValueError:
        text = json.dumps(_finite(message), separators=(",", ":"), allow_nan=False,
                          default=_plain)
    return text.encode()


def _number(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _object(title: str, properties: Mapping[str, Any], description: str = "") -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object",
            "properties": dict(properties), "required": list(properties)}


def _enum(title: str, names: Sequence[str]) -> dict[str, Any]:
    return {"title": title, "oneOf": [{"title": n, "const": i} for i, n in enumerate(names)]}


def _time(description: str) -> dict[str, Any]:
    return {"title": "time", "description": description, "type": "object",
            "properties": {"sec": {"type": "integer", "minimum": 0},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": _NS_PER_S - 1}},
            "required": ["sec", "nsec"]}


def _vector3(title: str, what: str) -> dict[str, Any]:
    return _object(title, {a: _number(f"{a} {what} (m)") for a in "xyz"})


_COLOR = _object("foxglove.Color", {c: _number(f"{name} between 0 and 1") for c, name in
                                    zip("rgba", ("red", "green", "blue", "alpha"))})
_POSE = _object("foxglove.Pose", {
    "position": _vector3("foxglove.Vector3", "coordinate"),
    "orientation": _object("foxglove.Quaternion", {a: _number(f"{a} value") for a in "xyzw"})})
_LINE = _object("foxglove.LinePrimitive", {
    "type": _enum("foxglove.LineType", ("LINE_STRIP", "LINE_LOOP", "LINE_LIST")),
    "pose": _POSE,
    "thickness": _number("line thickness (m, or pixels when scale_invariant)"),
    "scale_invariant": {"type": "boolean"},
    "points": {"type": "array", "items": _vector3("foxglove.Point3", "position")},
    "color": _COLOR,
    "colors": {"type": "array", "items": _COLOR},
    "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}},
}, "points connected by lines")


def _solid(title: str, description: str) -> dict[str, Any]:
    return _object(title, {"pose": _POSE, "size": _vector3("foxglove.Vector3", "size"),
                           "color": _COLOR}, description)


# Primitive arrays of a SceneEntity that this project leaves empty (declared, not constrained).
_UNUSED_PRIMITIVES = ("arrows", "cylinders", "triangles", "texts", "models")

SCENE_UPDATE_SCHEMA: dict[str, Any] = _object("foxglove.SceneUpdate", {
    "deletions": {"type": "array", "items": _object("foxglove.SceneEntityDeletion", {
        "timestamp": _time("only matching entities earlier than this are deleted"),
        "type": _enum("foxglove.SceneEntityDeletionType", ("MATCHING_ID", "ALL")),
        "id": {"type": "string"}})},
    "entities": {"type": "array", "items": _object("foxglove.SceneEntity", {
        "timestamp": _time("timestamp of the entity"),
        "frame_id": {"type": "string", "description": "frame of reference"},
        "id": {"type": "string", "description": "replaces any prior entity with this id"},
        "lifetime": {"title": "duration", "type": "object",
                     "properties": {"sec": {"type": "integer"},
                                    "nsec": {"type": "integer", "minimum": 0,
                                             "maximum": _NS_PER_S - 1}},
                     "required": ["sec", "nsec"]},
        "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array", "items": _object("foxglove.KeyValuePair", {
            "key": {"type": "string"}, "value": {"type": "string"}})},
        "lines": {"type": "array", "items": _LINE},
        "spheres": {"type": "array", "items": _solid("foxglove.SpherePrimitive",
                                                     "sphere or ellipsoid; size = diameters")},
        "cubes": {"type": "array", "items": _solid("foxglove.CubePrimitive", "box")},
        **{name: {"type": "array", "description": "not used by this project (empty)"}
           for name in _UNUSED_PRIMITIVES},
    }, "a visual element of the 3D scene")},
}, "an update to the entities displayed in a 3D scene")


class LogLevel(IntEnum):
    """Foxglove ``LogLevel``."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


LOG_SCHEMA: dict[str, Any] = _object("foxglove.Log", {
    "timestamp": _time("timestamp of the log message"),
    "level": _enum("foxglove.LogLevel", [lv.name for lv in LogLevel]),
    "message": {"type": "string"},
    "name": {"type": "string", "description": "process or node name"},
    "file": {"type": "string", "description": "file name"},
    "line": {"type": "integer", "minimum": 0, "maximum": 2**32 - 1,
             "description": "line number in the file"},
}, "a log message")


def record_schema(title: str, description: str, fields: Sequence[str],
                  integer_fields: Sequence[str] = ()) -> dict[str, Any]:
    """JSON Schema of a flat record: named numbers (``null`` for NaN), nothing nested.

    Parameters
    ----------
    title : str
        Schema name, e.g. ``"fourbar.RigMeasurement"``.
    description : str
        What one message is.
    fields : sequence of str
        Required number fields (name them with their unit, e.g. ``"alpha_rad"``).
    integer_fields : sequence of str
        Required integer fields (counts, codes, the tick index ``k``).

    Further number fields are allowed (e.g. one per lockstep twin).
    """
    number = {"type": ["number", "null"]}
    properties: dict[str, Any] = {name: {"type": "integer"} for name in integer_fields}
    properties.update({name: number for name in fields})
    return {"title": title, "description": description, "type": "object",
            "properties": properties, "required": list(properties),
            "additionalProperties": number}


@dataclass(frozen=True, eq=False)
class SceneBody:
    """One body of the 3D scene (the twin, the rig): a line strip per link, in the x-y plane.

    Attributes
    ----------
    id : str
        Entity id (one per body; a later update with the same id replaces it).
    links_m : tuple of ndarray
        Per-link polylines, each of shape (k, 2), k >= 2, in m (z = 0), e.g.
        ``Measurement.link_points_m``.
    color_rgba : tuple of float
        Red, green, blue, alpha in [0, 1].
    thickness_m : float
        Line width (m).
    """

    id: str
    links_m: tuple[np.ndarray, ...]
    color_rgba: tuple[float, float, float, float]
    thickness_m: float = 0.004


def _color(rgba: Sequence[float]) -> dict[str, float]:
    if len(rgba) != 4 or not all(0.0 <= c <= 1.0 for c in rgba):
        raise ValueError(f"color_rgba: expected 4 values in [0, 1], got {tuple(rgba)}")
    return dict(zip("rgba", map(float, rgba)))


_IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _line_strip(points_m: np.ndarray, color: dict[str, float], thickness_m: float
                ) -> dict[str, Any]:
    pts = np.asarray(points_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
        raise ValueError(f"link polyline: expected shape (k >= 2, 2) in m, got {pts.shape}")
    return {"type": 0, "pose": _IDENTITY_POSE, "thickness": thickness_m,
            "scale_invariant": False,
            "points": [{"x": x, "y": y, "z": 0.0} for x, y in pts.tolist()],
            "color": color, "colors": [], "indices": []}


def scene_update(bodies: Sequence[SceneBody], t_ns: int, frame_id: str = "world"
                 ) -> dict[str, Any]:
    """A ``foxglove.SceneUpdate`` message: one entity per body, one line strip per link.

    Parameters
    ----------
    bodies : sequence of SceneBody
        The bodies drawn at this instant.
    t_ns : int
        Epoch nanoseconds of the drawing (the entities' timestamp).
    frame_id : str
        Frame the points are given in.

    Returns
    -------
    dict
        The message, valid against :data:`SCENE_UPDATE_SCHEMA`.
    """
    ts = stamp(t_ns)
    entities = []
    for body in bodies:
        color = _color(body.color_rgba)
        entity: dict[str, Any] = {
            "timestamp": ts, "frame_id": frame_id, "id": body.id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
            "lines": [_line_strip(p, color, body.thickness_m) for p in body.links_m],
            "spheres": [], "cubes": []}
        entity.update({name: [] for name in _UNUSED_PRIMITIVES})
        entities.append(entity)
    return {"deletions": [], "entities": entities}


def log_event(event: Mapping[str, Any], clock: RunClock, *, level: LogLevel = LogLevel.WARNING,
              name: str = "twin", file: str = "", line: int = 0) -> dict[str, Any]:
    """A ``foxglove.Log`` message from a divergence event.

    Parameters
    ----------
    event : mapping
        ``{"t": run time (s), "channel": str, "kind": str, "magnitude": float, "cause": str}``.
    clock : RunClock
        Maps the event's ``t`` onto the epoch.
    level : LogLevel
        Severity shown by Foxglove.
    name : str
        Which part of the twin raised it (Foxglove's "process or node name").
    file, line : str, int
        Source location, when there is one (Foxglove's fields; empty and 0 otherwise).

    Returns
    -------
    dict
        The message, valid against :data:`LOG_SCHEMA`.
    """
    missing = {"t", "channel", "kind", "magnitude", "cause"} - set(event)
    if missing:
        raise ValueError(f"event: expected keys t, channel, kind, magnitude, cause; "
                         f"missing {sorted(missing)}")
    text = (f"{event['kind']} on {event['channel']} at t = {float(event['t']):.4f} s: "
            f"magnitude {float(event['magnitude']):.4g} ({event['cause']})")
    return {"timestamp": stamp(clock.t_ns(float(event["t"]))), "level": int(level),
            "message": text, "name": name, "file": file, "line": int(line)}
