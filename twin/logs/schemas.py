"""What the run log's messages look like: epoch stamps, record schemas, scene and event messages.

Foxglove recognises its well-known messages by schema name; the scene (``foxglove.SceneUpdate``,
the 3D panel) and the divergence events (``foxglove.Log``, the Log panel) are built here as the
SDK's own message objects (``foxglove.messages``), so they carry Foxglove's published schemas
(protobuf, the descriptors the SDK ships) in the file and on the live stream.  The project's own
flat records (one number per field, e.g. ``fourbar.RigMeasurement``) are JSON with the schema
of :func:`record_schema`, which declares as *required* every field the project always emits, so
a ``jsonschema`` check of a logged record is a real check.

Records are compact JSON (:func:`encode_json`): numpy values become numbers, NaN and infinity
``null`` (JSON has no NaN).  Times are real epoch nanoseconds (a zero stamp breaks Foxglove's
time range): a :class:`RunClock` maps a run's ``t_s`` onto the wall-clock instant the run
started.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import foxglove.messages as fm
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


def record_schema(title: str, description: str, fields: Sequence[str],
                  integer_fields: Sequence[str] = (), optional_fields: Sequence[str] = (),
                  optional_integer_fields: Sequence[str] = ()) -> dict[str, Any]:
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
    optional_fields, optional_integer_fields : sequence of str
        Fields that only some writers emit (e.g. the simulated sensors of ``twin step``).

    Further number fields are allowed (e.g. one per lockstep twin).
    """
    number = {"type": ["number", "null"]}
    integer = {"type": "integer"}
    properties: dict[str, Any] = {name: integer for name in integer_fields}
    properties.update({name: number for name in fields})
    required = list(properties)
    properties.update({name: integer for name in optional_integer_fields})
    properties.update({name: number for name in optional_fields})
    return {"title": title, "description": description, "type": "object",
            "properties": properties, "required": required, "additionalProperties": number}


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


def _color(rgba: Sequence[float]) -> fm.Color:
    if len(rgba) != 4 or not all(0.0 <= c <= 1.0 for c in rgba):
        raise ValueError(f"color_rgba: expected 4 values in [0, 1], got {tuple(rgba)}")
    return fm.Color(**dict(zip("rgba", map(float, rgba))))


def timestamp(t_ns: int) -> fm.Timestamp:
    """Foxglove's ``Timestamp`` of epoch nanoseconds."""
    sec, nsec = divmod(int(t_ns), _NS_PER_S)
    return fm.Timestamp(sec=sec, nsec=nsec)


_IDENTITY_POSE = fm.Pose(position=fm.Vector3(x=0.0, y=0.0, z=0.0),
                         orientation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def _line_strip(points_m: np.ndarray, color: fm.Color, thickness_m: float) -> fm.LinePrimitive:
    pts = np.asarray(points_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
        raise ValueError(f"link polyline: expected shape (k >= 2, 2) in m, got {pts.shape}")
    return fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=_IDENTITY_POSE,
                            thickness=thickness_m,
                            points=[fm.Point3(x=x, y=y, z=0.0) for x, y in pts.tolist()],
                            color=color)


def scene_update(bodies: Sequence[SceneBody], t_ns: int, frame_id: str = "world"
                 ) -> fm.SceneUpdate:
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
    foxglove.messages.SceneUpdate
    """
    ts = timestamp(t_ns)
    entities = [fm.SceneEntity(timestamp=ts, frame_id=frame_id, id=body.id, lines=[
        _line_strip(p, _color(body.color_rgba), body.thickness_m) for p in body.links_m])
        for body in bodies]
    return fm.SceneUpdate(entities=entities)


def event_text(event: Mapping[str, Any]) -> str:
    """The one line an event is logged as: ``KIND on CHANNEL at t = T s: magnitude M (CAUSE)``.

    ``event`` holds ``t`` (run time, s), ``channel``, ``kind``, ``magnitude`` and ``cause``
    (:func:`twin.logs.replay.logged_events` reads the line back).
    """
    missing = {"t", "channel", "kind", "magnitude", "cause"} - set(event)
    if missing:
        raise ValueError(f"event: expected keys t, channel, kind, magnitude, cause; "
                         f"missing {sorted(missing)}")
    return (f"{event['kind']} on {event['channel']} at t = {float(event['t']):.4f} s: "
            f"magnitude {float(event['magnitude']):.4g} ({event['cause']})")


def log_event(event: Mapping[str, Any], clock: RunClock, *,
              level: fm.LogLevel = fm.LogLevel.Warning, name: str = "twin", file: str = "",
              line: int = 0, details: Sequence[str] = ()) -> fm.Log:
    """A ``foxglove.Log`` message from a divergence event.

    Parameters
    ----------
    event : mapping
        ``{"t": run time (s), "channel": str, "kind": str, "magnitude": float, "cause": str}``.
    clock : RunClock
        Maps the event's ``t`` onto the epoch.
    level : foxglove.messages.LogLevel
        Severity shown by Foxglove.
    name : str
        Which part of the twin raised it (Foxglove's "process or node name").
    file, line : str, int
        Source location, when there is one (Foxglove's fields; empty and 0 otherwise).
    details : sequence of str
        Appended to the line, each after ``"; "`` (where, what the diagnosis saw).

    Returns
    -------
    foxglove.messages.Log
    """
    text = "; ".join((event_text(event), *details))
    return fm.Log(timestamp=timestamp(clock.t_ns(float(event["t"]))), level=level,
                  message=text, name=name, file=file, line=int(line))
