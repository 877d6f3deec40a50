"""What the divergence monitor reports: an :class:`Event` (where the rig and its twin part ways)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

CAUSES = ("sensor", "stiffness", "actuator", "load", "model")


@dataclass(frozen=True)
class Event:
    """Something the monitor saw.

    Attributes
    ----------
    t : float
        When the monitor knew: the rig time of the frame it knew on (s from the run's first
        frame, its sequence number times T).
    channel : str
        The residual that moved most: ``alpha``, ``C1``, ``C3`` or ``torque``.
    kind : str
        ``spike`` (one frame far out), ``shift`` (a persistent change), ``disturbance`` (the
        torque residual) or ``frequency`` (a link's vibration frequency).
    magnitude : float
        How far it moved, in the channel's unit (sectors, 1/m, N m; relative for frequency).
    cause : str
        One of :data:`CAUSES`.
    where : str
        Which part: ``encoder``, ``C1``, ``C3``, ``crank``, ``coupler``, ``follower``,
        ``drive``, ``tip`` ...
    estimate : dict
        The cause's size where the pattern gives it: ``offset`` (sensor, channel units),
        ``torque_gain`` (actuator), ``ej_factor`` (stiffness).
    detail : str
        The evidence, in words.
    """

    t: float
    channel: str
    kind: str
    magnitude: float
    cause: str
    where: str
    estimate: dict = field(default_factory=dict)
    detail: str = ""

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def summary(self) -> str:
        """One line for people."""
        size = ", ".join(f"{k} {v:.4g}" for k, v in self.estimate.items())
        return (f"t = {self.t:.3f} s  {self.channel:<6} {self.kind:<11} {self.magnitude:+.4g}  "
                f"{self.cause} ({self.where}{', ' + size if size else ''})")
