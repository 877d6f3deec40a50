"""The step experiment under each interpretation the paper leaves open, side by side.

Every choice the paper does not settle (eq. 29's use of T, the discretisation of D(s) and of the
drive's low-pass, the vibration signs, the ground pivot, the mesh, the signal chain's resolution)
is a :class:`Variant` of the default configuration; :func:`run_variants` runs the experiment for
each so that the Table 4 features show why the defaults are what they are.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from controller.config import ControllerConfig
from hil.sensors import SimulatedSensors
from hil.signals import SensorFrame, SignalConfig
from model_builder.engines import make_plant
from model_builder.plant import Measurement, Plant
from model_builder.spec import LinkageSpec
from twin.loop.configuration import Configuration
from twin.loop.experiments import StepRun, run_step
from twin.loop.metrics import StepResponseFeatures, step_run_features

Setup = tuple[LinkageSpec, ControllerConfig, SignalConfig]


@dataclass(frozen=True)
class Variant:
    """One alternative: a name, what it changes, and how it changes (spec, gains, signals)."""

    name: str
    description: str
    change: Callable[[LinkageSpec, ControllerConfig, SignalConfig], Setup]
    mesh: tuple[int, int, int] | None = None
    n_sensor_substeps: int = 1


def _same(s, g, c):
    return s, g, c


def _gains(**kw):
    return lambda s, g, c: (s, replace(g, **kw), c)


def _signals(**kw):
    return lambda s, g, c: (s, g, replace(c, **kw))


def _pivot(angle_deg: float, branch: int):
    return lambda s, g, c: (replace(s, ground_angle_rad=math.radians(angle_deg), branch=branch),
                            g, c)


VARIANTS = (
    Variant("default", "the defaults of the spec's [controller] and [signals]", _same),
    Variant("integral per_sample", "M_i = Ki sum(e) (Ki in N m/sector)",
            _gains(integral_reading="per_sample")),
    Variant("derivative backward_euler", "D(s) by the backward difference",
            _gains(derivative_discretisation="backward_euler")),
    Variant("derivative limit on state", "S1 also clips the filter's memory",
            _gains(derivative_limit="state")),
    Variant("lowpass zoh", "drive low-pass step-invariant (angle held over T)",
            _signals(lowpass_discretisation="zoh")),
    Variant("lowpass tustin", "drive low-pass bilinear", _signals(lowpass_discretisation="tustin")),
    Variant("lowpass none", "no drive low-pass", _signals(lowpass_discretisation="none")),
    Variant("lowpass sampled at T/8", "reference for the low-pass: the plant read 8x per tick "
            "(same held torque), the filter run at T/8", _same, n_sensor_substeps=8),
    Variant("ideal ADC/DAC", "24-bit ADC and DAC (encoder unchanged)",
            _signals(adc_bits=24, dac_bits=24)),
    Variant("paper mesh 1,2,2", "the paper's five-element ERLS mesh", _same, mesh=(1, 2, 2)),
    Variant("sign c1 flipped", "M_c1 = +Kc1 Cbar_1", _gains(vibration_sign_c1=1)),
    Variant("sign c3 flipped", "M_c3 = -Kc3 Cbar_3", _gains(vibration_sign_c3=-1)),
    Variant("pivot 180 deg, branch -1", "D = (-0.3588, 0), C above the ground line",
            _pivot(180.0, -1)),
    Variant("pivot 180 deg, branch +1", "its mirror image about the x axis", _pivot(180.0, 1)),
    Variant("pivot -90 deg, branch -1", "D = (0, -0.3588)", _pivot(-90.0, -1)),
)


@dataclass(frozen=True)
class VariantResult:
    """Features with and without vibration control, or the error that stopped a run."""

    variant: Variant
    with_vc: StepResponseFeatures | None
    without_vc: StepResponseFeatures | None
    error: str = ""


def run_variants(configuration: Configuration, names: list[str] | None = None,
                 engine: str = "erls") -> list[VariantResult]:
    """Run the step experiment (with and without vibration control) for each variant."""
    out = []
    for v in VARIANTS:
        if names is not None and v.name not in names:
            continue
        s, g, c = v.change(configuration.linkage, configuration.controller,
                           configuration.signals)
        changed = replace(configuration, linkage=s, controller=g, signals=c)
        features: list[StepResponseFeatures | None] = []
        error = ""
        for vib in (True, False):
            run = _run(v, changed, engine, vib)
            if run.status == "completed":
                features.append(step_run_features(run))
            else:
                features.append(None)
                error = f"{'with' if vib else 'without'} vibration control: {run.message}"
        out.append(VariantResult(v, *features, error))
    return out


def _run(v: Variant, configuration: Configuration, engine: str, vib: bool) -> StepRun:
    if v.n_sensor_substeps == 1:
        return run_step(configuration, engine=engine, mesh=v.mesh, vibration_control=vib)
    plant = SubsampledPlant(make_plant(engine, configuration.linkage, v.mesh),
                            v.n_sensor_substeps)
    sensors = SubsampledSensors(configuration.signals, configuration.sampling_time_s, plant)
    return run_step(configuration, vibration_control=vib, plant=plant, sensors=sensors)


class SubsampledPlant:
    """A plant advanced in ``n_sub`` equal parts of each interval (same torque), keeping the
    crank angle at every part so that a sensor can filter it at the finer rate."""

    def __init__(self, plant: Plant, n_sub: int) -> None:
        self.plant = plant
        self.name = plant.name
        self.n_sub = n_sub
        self.alphas: list[float] = []

    @property
    def holding_torque_nm(self) -> float:
        return self.plant.holding_torque_nm

    @property
    def status(self) -> str:
        return self.plant.status

    @property
    def message(self) -> str:
        return self.plant.message

    @property
    def t_s(self) -> float:
        return self.plant.t_s

    @property
    def n_steps(self) -> int:
        return self.plant.n_steps

    def reset(self, alpha0_rad: float) -> Measurement:
        m = self.plant.reset(alpha0_rad)
        self.alphas = [m.alpha_rad]
        return m

    def advance(self, torque_nm: float, dt_s: float) -> Measurement:
        self.alphas = []
        for _ in range(self.n_sub):
            m = self.plant.advance(torque_nm, dt_s / self.n_sub)
            self.alphas.append(m.alpha_rad)
        return m


class SubsampledSensors(SimulatedSensors):
    """The drive's low-pass run on every part of a :class:`SubsampledPlant` interval."""

    def __init__(self, cfg: SignalConfig, sampling_time_s: float, plant: SubsampledPlant
                 ) -> None:
        super().__init__(cfg, sampling_time_s / plant.n_sub)
        self.plant = plant

    def read(self, measurement: Measurement) -> SensorFrame:
        for alpha in self.plant.alphas[:-1]:
            self._filter(alpha)
        self.plant.alphas = []
        return super().read(measurement)


def variants_markdown(results: list[VariantResult]) -> str:
    """A Markdown table of the Table 4 features of each variant (with / without vibration
    control)."""
    head = ("| variant | overshoot deg (%) | settling s | rise s | response s | peak N m "
            "| C1, C3 decay s | without VC: overshoot %, settling s |")
    lines = [head, "|" + "---|" * 8]
    for r in results:
        f, n = r.with_vc, r.without_vc
        cells = [r.variant.name]
        if f is None:
            cells += ["failed"] * 6
        else:
            cells += [f"{f.overshoot_deg:.2f} ({f.overshoot_pct:.2f})",
                      f"{f.settling_time_s:.3f}", f"{f.rise_time_s:.3f}",
                      f"{f.response_time_s:.3f}", f"{f.peak_torque_nm:.2f}",
                      f"{f.c1_decay_s:.3f}, {f.c3_decay_s:.3f}"]
        cells.append("failed" if n is None else
                     f"{n.overshoot_pct:.2f}, {n.settling_time_s:.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
