"""Process properties (thesis 2.2.2): tolerance bands, process windows, redundant DoF.

Deviations are of the TCP frame T w.r.t. the manufacturing frame M, expressed in M:
displacement d = p_M^T (2.26) and roll-pitch-yaw phi of R_M^T (2.27).

Each of the six components (x, y, z, rx, ry, rz) has a mode:
- ``exact``: equality constraint (5.13)/(5.20)-(5.21): deviation held at 0.
- ``window``: hard bounds [min, max] (5.14)/(5.22); ``weight`` > 0 adds the soft
  penalty (5.12)/(5.18)-(5.19) that pulls the deviation toward 0 inside the window.
- ``free``: a redundant DoF (e.g. spray-jet spin): neither penalised nor constrained.
Presets reproduce Tab. 5.1 (drawing) and Tab. 5.2 (spraying) and common processes.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from cellsvc.errors import InvalidInput
from cellsvc.units import DEG as _DEG
from cellsvc.validation import MAX_TCP_SPEED

AXES = ("x", "y", "z", "rx", "ry", "rz")
DEG = _DEG  # rad per degree (cellsvc.units)


class AxisTolerance(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mode: Literal["exact", "window", "free"] = "exact"
    min: float = Field(default=0.0, allow_inf_nan=False)
    max: float = Field(default=0.0, allow_inf_nan=False)
    weight: float = Field(default=0.0, ge=0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _bounds(self) -> AxisTolerance:
        if self.mode == "window" and not self.min < self.max:
            raise ValueError(f"window needs min < max (got {self.min} .. {self.max})")
        if self.mode == "window" and not self.min <= 0.0 <= self.max:
            raise ValueError("window must contain 0 (the nominal pose)")
        return self

    @classmethod
    def exact(cls) -> AxisTolerance:
        return cls(mode="exact")

    @classmethod
    def window(cls, lo: float, hi: float, weight: float = 1.0) -> AxisTolerance:
        return cls(mode="window", min=lo, max=hi, weight=weight)

    @classmethod
    def free(cls) -> AxisTolerance:
        return cls(mode="free")


class CollisionSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    enabled: bool = True
    hard_min_distance: float = Field(default=0.0, ge=0, description="(5.29): d >= this, m")
    soft_activation_distance: float = Field(default=0.05, ge=0, description="(5.28), m")
    soft_weight: float = Field(default=1.0, ge=0)
    interpolation_step: float = Field(
        default=0.02, gt=0, description="max joint step (rad) between collision checks"
    )


# Sunrise Cartesian impedance ranges (as libiiwa documents them, docs/source/intro/protocol.rst:
# translational stiffness 0..5000 N/m, rotational 0..300 N m/rad, damping 0.1..1).
MAX_TRANSL_STIFFNESS = 5000.0
MAX_ROT_STIFFNESS = 300.0


class ContactSpec(BaseModel):
    """A contact process (thesis 3.3-3.4: hybrid force/motion, f_d along the tool z) as the
    LBR iiwa's Cartesian impedance control executes it: the commanded path is offset into
    the surface so the impedance spring (plus an optional additional control force) presses
    with ``force_n``. Units: N, N/m, N m/rad, m, m/s."""

    model_config = ConfigDict(extra="forbid")
    force_n: float = Field(gt=0, le=150, allow_inf_nan=False,
                           description="desired normal force f_d, N")
    stiffness_z: float = Field(default=500.0, gt=0, le=MAX_TRANSL_STIFFNESS,
                               allow_inf_nan=False, description="along the tool z, N/m")
    stiffness_lateral: float = Field(default=3000.0, gt=0, le=MAX_TRANSL_STIFFNESS,
                                     allow_inf_nan=False, description="tool x and y, N/m")
    stiffness_rot: float = Field(default=200.0, gt=0, le=MAX_ROT_STIFFNESS,
                                 allow_inf_nan=False, description="A, B, C, N m/rad")
    damping: float = Field(default=0.7, ge=0.1, le=1.0, allow_inf_nan=False,
                           description="Lehr's damping ratio, all Cartesian DoF")
    force_limit_n: float = Field(default=15.0, gt=0, le=300, allow_inf_nan=False,
                                 description="max control force / break above this, N")
    contact_threshold_n: float = Field(default=1.5, gt=0, allow_inf_nan=False,
                                       description="force that detects contact, N")
    additional_force_n: float = Field(
        default=0.0, ge=0, allow_inf_nan=False,
        description="share of f_d applied as the additional control force along tool z "
                    "(the rest comes from the offset spring), N")
    search_depth_m: float = Field(default=0.01, gt=0, le=0.1, allow_inf_nan=False,
                                  description="how far past the nominal surface the "
                                              "approach searches for contact, m")
    search_speed_m_s: float = Field(default=0.005, gt=0, le=0.1, allow_inf_nan=False)
    misplacement_m: float = Field(default=0.001, gt=0, le=0.05, allow_inf_nan=False,
                                  description="part shift along its normal reported, m")

    @model_validator(mode="after")
    def _consistent(self) -> ContactSpec:
        if self.force_limit_n <= self.force_n:
            raise ValueError("force_limit_n must be above force_n")
        if self.contact_threshold_n >= self.force_limit_n:
            raise ValueError("contact_threshold_n must be below force_limit_n")
        if self.additional_force_n > self.force_n:
            raise ValueError("additional_force_n must not exceed force_n")
        return self


class ProcessSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = "custom"
    # "contact": a force-controlled process (``contact`` holds its force and impedance);
    # only the Sunrise target can execute it (KRL needs KUKA.ForceTorqueControl).
    kind: Literal["motion", "contact"] = "motion"
    contact: ContactSpec | None = None
    tolerances: dict[str, AxisTolerance] = Field(
        default_factory=lambda: {a: AxisTolerance.exact() for a in AXES}
    )
    # Optional nonlinear orientation window: angle between z_T and z_M <= tilt_cone (rad).
    tilt_cone: float | None = Field(default=None, gt=0, le=math.pi / 2)
    speed: float | None = Field(default=None, gt=0, le=MAX_TCP_SPEED,
                                description="TCP speed on process, m/s")
    approach_distance: float = Field(default=0.05, ge=0, description="m, along -z_M")
    collision: CollisionSpec = Field(default_factory=CollisionSpec)
    continuity_weight: float = Field(default=1.0, ge=0, description="(5.32)")
    centering_weight: float = Field(default=0.01, ge=0, description="(5.34)")
    # Per-segment overrides of the tolerances: {segment index: {axis: AxisTolerance}}.
    segment_overrides: dict[int, dict[str, AxisTolerance]] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _axes(self) -> ProcessSpec:
        if self.kind == "contact" and self.contact is None:
            raise ValueError("kind 'contact' needs contact (force_n, stiffness, ...)")
        if self.kind != "contact" and self.contact is not None:
            raise ValueError("contact parameters need kind 'contact'")
        unknown = set(self.tolerances) - set(AXES)
        if unknown:
            raise ValueError(f"unknown tolerance axes {sorted(unknown)}; use {AXES}")
        for a in AXES:
            self.tolerances.setdefault(a, AxisTolerance.exact())
        for seg, over in self.segment_overrides.items():
            bad = set(over) - set(AXES)
            if bad:
                raise ValueError(f"segment_overrides[{seg}]: unknown axes {sorted(bad)}")
        return self

    def for_segment(self, segment: int) -> dict[str, AxisTolerance]:
        tol = dict(self.tolerances)
        tol.update(self.segment_overrides.get(segment, {}))
        return tol

    @property
    def redundant_axes(self) -> list[str]:
        return [a for a in AXES if self.tolerances[a].mode == "free"]

    @classmethod
    def preset(cls, name: str) -> ProcessSpec:
        try:
            factory = _PRESETS[name]
        except KeyError:
            raise InvalidInput(
                f"unknown process preset {name!r}; choose from {sorted(_PRESETS)}",
                field="process",
            ) from None
        return factory()


# Every preset keeps a hard safety distance (5.29) > 0: with 0 the optimiser's soft term
# lets a start ride an obstacle's surface at 0 m, and the between-pose check then rejects it
# for a numerical -1e-10 m (issue 13).
PRESET_HARD_MIN_DISTANCE = 0.002  # m


def _spec(name: str, speed: float, collision: CollisionSpec | None = None,
          continuity_weight: float = 1.0, centering_weight: float = 0.01,
          **tol: AxisTolerance) -> ProcessSpec:
    t = {a: AxisTolerance.exact() for a in AXES}
    t.update(tol)
    return ProcessSpec(name=name, tolerances=t, speed=speed,
                       collision=collision or CollisionSpec(
                           hard_min_distance=PRESET_HARD_MIN_DISTANCE),
                       continuity_weight=continuity_weight, centering_weight=centering_weight)


def _drawing() -> ProcessSpec:
    # Tab. 5.1: nib position exact; orientation +-40 deg about x, y, +-20 deg about z,
    # A_o = diag(1, 1, 30) (the rectangular nib makes spin the costly deviation); collision
    # (5.28) A_v = 1e3 active within 40 mm, (5.29) >= 2 mm; continuity (5.32) A_s = 5 (the
    # per-joint factors diag(2, 2, 1, ...) are the robot-specific option continuity_scale);
    # centring (5.34) 0.1. Equal to cellsvc.scenarios.drawing.table_5_1_process().
    return _spec("drawing", 0.05,
                 collision=CollisionSpec(hard_min_distance=PRESET_HARD_MIN_DISTANCE,
                                         soft_activation_distance=0.04, soft_weight=1e3,
                                         interpolation_step=0.01),
                 continuity_weight=5.0, centering_weight=0.1,
                 rx=AxisTolerance.window(-40 * DEG, 40 * DEG, 1.0),
                 ry=AxisTolerance.window(-40 * DEG, 40 * DEG, 1.0),
                 rz=AxisTolerance.window(-20 * DEG, 20 * DEG, 30.0))


def _spraying() -> ProcessSpec:
    # Tab. 5.2 / (5.41): x, y exact; z in [-55, 45] mm with A_p,z = 90; rx, ry exact;
    # spin about z free; collision (5.28) A_v = 1e4 within 30 mm, (5.29) >= 2 mm;
    # continuity (5.32) A_s = 5 I; centring 0.1. Equal to table_5_2_process().
    return _spec("spraying", 0.2,
                 collision=CollisionSpec(hard_min_distance=PRESET_HARD_MIN_DISTANCE,
                                         soft_activation_distance=0.03, soft_weight=1e4,
                                         interpolation_step=0.02),
                 continuity_weight=5.0, centering_weight=0.1,
                 z=AxisTolerance.window(-0.055, 0.045, 90.0),
                 rz=AxisTolerance.free())


def _cutting() -> ProcessSpec:
    # Knife: position exact, tilt inside a cone, no redundant DoF.
    s = _spec("cutting", 0.05,
              rx=AxisTolerance.window(-10 * DEG, 10 * DEG, 1.0),
              ry=AxisTolerance.window(-10 * DEG, 10 * DEG, 1.0))
    s.tilt_cone = 10 * DEG
    return s


def _trimming() -> ProcessSpec:
    # Rotating trim tool (thesis Ch. 4): spin axis free, small tilt allowed.
    return _spec("trimming", 0.05,
                 rx=AxisTolerance.window(-5 * DEG, 5 * DEG, 1.0),
                 ry=AxisTolerance.window(-5 * DEG, 5 * DEG, 1.0),
                 rz=AxisTolerance.free())


def _welding() -> ProcessSpec:
    # Torch rotation about its axis free; work/travel angles within +-15 deg.
    return _spec("welding", 0.01,
                 rx=AxisTolerance.window(-15 * DEG, 15 * DEG, 1.0),
                 ry=AxisTolerance.window(-15 * DEG, 15 * DEG, 1.0),
                 rz=AxisTolerance.free())


def _polishing() -> ProcessSpec:
    # Disk: position exact with a little compliance along z, tilt +-5 deg, spin free.
    return _spec("polishing", 0.1,
                 z=AxisTolerance.window(-0.002, 0.002, 10.0),
                 rx=AxisTolerance.window(-5 * DEG, 5 * DEG, 1.0),
                 ry=AxisTolerance.window(-5 * DEG, 5 * DEG, 1.0),
                 rz=AxisTolerance.free())


def _contact_drawing() -> ProcessSpec:
    # Thesis 3.3-3.4 (Fig. 3.18): the pen held at f_d = 3 N along the tool axis on a 3D part;
    # the drawing tolerances of Tab. 5.1, soft along z so a millimetre of misplacement
    # changes the force by k_z * 1 mm = 0.5 N only.
    s = _drawing()
    s.name, s.kind = "contact_drawing", "contact"
    s.contact = ContactSpec(force_n=3.0, stiffness_z=500.0, stiffness_lateral=3000.0,
                            stiffness_rot=200.0, damping=0.7, force_limit_n=15.0,
                            contact_threshold_n=1.5)
    return s


def _contact_polishing() -> ProcessSpec:
    # Polishing disk pressed with 20 N: stiffer along z, a higher force limit.
    s = _polishing()
    s.kind = "contact"
    # the force comes from the spring: z held exactly (a planned z deviation would change it)
    s.tolerances["z"] = AxisTolerance.exact()
    s.contact = ContactSpec(force_n=20.0, stiffness_z=2000.0, stiffness_lateral=4000.0,
                            stiffness_rot=250.0, damping=0.7, force_limit_n=60.0,
                            contact_threshold_n=5.0, search_depth_m=0.02)
    return s


_PRESETS = {
    "drawing": _drawing,
    "spraying": _spraying,
    "cutting": _cutting,
    "trimming": _trimming,
    "welding": _welding,
    "polishing": _contact_polishing,
    "polishing_position": _polishing,
    "contact_drawing": _contact_drawing,
}
PRESET_NAMES = tuple(sorted(_PRESETS))
