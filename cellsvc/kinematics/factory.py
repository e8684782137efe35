"""`robot_model(spec)`: built-in name, RobotSpec, dict, or a path to a .urdf / DH .json."""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import TypeAdapter, ValidationError

from cellsvc.errors import InvalidInput
from cellsvc.files import check_local_file
from cellsvc.kinematics.builtins import (
    BUILTIN_NAMES,
    IIWA_D_BS,
    IIWA_D_EW,
    IIWA_D_SE,
    IIWA_D_WF_MEDIA,
    IIWA_D_WF_STANDARD,
    IIWA_INERTIA,
    IIWA_INERTIA_SOURCE,
    IIWA_JOINTS,
    IIWA_Q_MAX,
    IIWA_Q_MIN,
    IIWA_TAU_MAX,
    IIWA_TAU_SOURCE,
    IIWA_V_MAX,
    KR8_A1,
    KR8_A2,
    KR8_A3,
    KR8_D4,
    KR8_DH,
    KR8_JOINTS,
    KR8_Q_MAX,
    KR8_Q_MIN,
    KR8_V_MAX,
    chain_model,
    default_a_max,
    default_j_max,
)
from cellsvc.kinematics.capsules import chain_capsules, iiwa_capsules, kr8_capsules
from cellsvc.kinematics.dh import DHChain, dh_pinocchio_model
from cellsvc.kinematics.robot import FloatArray, IKBatchFn, IKFactory, RobotModel
from cellsvc.kinematics.spherical_ik import SphericalWristIK, is_ortho_parallel_spherical
from cellsvc.model.robot import BuiltinRobotSpec, DHRobotSpec, RobotSpec, URDFRobotSpec

_SPEC_ADAPTER: TypeAdapter[Any] = TypeAdapter(RobotSpec)


class _SphericalSolve:
    """IKBatchFn of a :class:`SphericalWristIK` (psi_step is ignored: no redundancy)."""

    def __init__(self, solver: SphericalWristIK) -> None:
        self.solver = solver

    def __call__(self, H: FloatArray, psi_step: float | None) -> list[FloatArray]:
        return self.solver.solve(H)

    def flat(self, H: FloatArray, psi_step: float | None) -> tuple[FloatArray, np.ndarray]:
        """All solutions as one array and the counts per pose (RobotModel.ik_batch_flat)."""
        return self.solver.solve_flat(H)


def _spherical_ik_factory(chain: DHChain) -> IKFactory:
    def factory(q_min: FloatArray, q_max: FloatArray) -> IKBatchFn:
        return _SphericalSolve(SphericalWristIK(chain, np.asarray(q_min), np.asarray(q_max)))

    return factory


# ---------------------------------------------------------------- KR8 R1620
def _kr8_singularity(q: FloatArray, tol: float) -> dict[str, bool]:
    q2, q3, q5 = q[1], q[2], q[4]
    c = KR8_A1 + KR8_A2 * np.cos(q2) + KR8_A3 * np.cos(np.pi / 2 - q2 - q3) \
        + KR8_D4 * np.sin(np.pi / 2 - q2 - q3)
    q3_sing = np.pi / 2 - np.arctan(KR8_D4 / KR8_A3)
    return {
        "A.3a": bool(abs(np.sin(q5)) < tol),  # wrist: q5 = 0
        "A.3b": bool(abs(q3 - q3_sing) < tol),  # elbow stretched: q3 ~ 1.7 deg
        "A.3c": bool(abs(c) < tol),  # shoulder: wrist centre on the A1 axis
    }


def _kr8() -> RobotModel:
    model, fid = chain_model("kuka_kr8_r1620", KR8_JOINTS, np.eye(4), KR8_Q_MIN, KR8_Q_MAX,
                             KR8_V_MAX)
    a_max = default_a_max(KR8_V_MAX)
    factory = _spherical_ik_factory(KR8_DH)
    return RobotModel(
        name="kuka_kr8_r1620",
        model=model,
        flange_frame_id=fid,
        q_min=KR8_Q_MIN.copy(),
        q_max=KR8_Q_MAX.copy(),
        v_max=KR8_V_MAX.copy(),
        a_max=a_max,
        j_max=default_j_max(a_max),
        controller_sign=np.ones(6),
        controller_offset=np.zeros(6),
        capsules=kr8_capsules(),
        ik_solver=factory(KR8_Q_MIN, KR8_Q_MAX),
        ik_kind="spherical_wrist",
        singularity_fn=_kr8_singularity,
        info={"ik_factory": factory, "dh": KR8_DH, "source": "thesis Tab. A.2"},
    )


# ---------------------------------------------------------------- LBR iiwa 14 R820
def _iiwa_singularity(q: FloatArray, tol: float) -> dict[str, bool]:
    def z(x: float) -> bool:
        return bool(abs(np.sin(x)) < tol)

    def ninety(x: float) -> bool:
        return bool(abs(np.cos(x)) < tol)

    return {
        "A.1a": z(q[3]),
        "A.1b": z(q[1]) and ninety(q[2]),
        "A.1c": z(q[1]) and z(q[5]),
        "A.1d": ninety(q[4]) and z(q[5]),
    }


def _iiwa_ik_factory(d_wf: float) -> IKFactory:
    def factory(q_min: FloatArray, q_max: FloatArray) -> IKBatchFn:
        from cellsvc.kinematics.iiwa_adapter import make_iiwa_solver

        return make_iiwa_solver(d_bs=IIWA_D_BS, d_se=IIWA_D_SE, d_ew=IIWA_D_EW, d_wf=d_wf,
                                q_min=np.asarray(q_min), q_max=np.asarray(q_max))

    return factory


def _iiwa(name: str, d_wf: float) -> RobotModel:
    flange = np.eye(4)
    # The last joint origin (A7) is 0.081 m above A6; the flange is d_wf above A6.
    flange[2, 3] = d_wf - IIWA_JOINTS[-1][0][2]
    model, fid = chain_model(name, IIWA_JOINTS, flange, IIWA_Q_MIN, IIWA_Q_MAX, IIWA_V_MAX,
                             inertias=IIWA_INERTIA, tau_max=IIWA_TAU_MAX)
    a_max = default_a_max(IIWA_V_MAX)
    factory = _iiwa_ik_factory(d_wf)
    try:
        solver = factory(IIWA_Q_MIN, IIWA_Q_MAX)
        kind = "iiwa_arm_angle"
    except ImportError:  # iiwa_ik not available: numeric fallback
        solver, kind = None, "numeric"
        factory = None
    return RobotModel(
        name=name,
        model=model,
        flange_frame_id=fid,
        q_min=IIWA_Q_MIN.copy(),
        q_max=IIWA_Q_MAX.copy(),
        v_max=IIWA_V_MAX.copy(),
        a_max=a_max,
        j_max=default_j_max(a_max),
        controller_sign=np.ones(7),
        controller_offset=np.zeros(7),
        redundancy=1,
        capsules=iiwa_capsules(d_wf),
        ik_solver=solver,
        ik_kind=kind,
        singularity_fn=_iiwa_singularity,
        info={"ik_factory": factory, "d_wf": d_wf, "source": "thesis Tab. A.1",
              "inertia_source": IIWA_INERTIA_SOURCE, "tau_source": IIWA_TAU_SOURCE},
        has_dynamics=True,
        tau_max=IIWA_TAU_MAX.copy(),
    )


@lru_cache(maxsize=8)
def _builtin(name: str) -> RobotModel:
    if name == "kuka_kr8_r1620":
        return _kr8()
    if name == "kuka_lbr_iiwa14_r820":
        return _iiwa(name, IIWA_D_WF_STANDARD)
    if name == "kuka_lbr_iiwa14_r820_media_flange":
        return _iiwa(name, IIWA_D_WF_MEDIA)
    raise InvalidInput(
        f"unknown built-in robot {name!r}; known: {', '.join(BUILTIN_NAMES)}", field="robot"
    )


# ---------------------------------------------------------------- custom DH
def _chain_from_spec(spec: DHRobotSpec) -> DHChain:
    j = spec.joints
    return DHChain(
        d=np.array([x.d for x in j]),
        a=np.array([x.a for x in j]),
        alpha=np.array([x.alpha for x in j]),
        theta_offset=np.array([x.theta_offset for x in j]),
        flange=np.asarray(spec.flange, dtype=float),
    )


def _dh_robot(spec: DHRobotSpec) -> RobotModel:
    chain = _chain_from_spec(spec)
    j = spec.joints
    q_min = np.array([x.q_min for x in j])
    q_max = np.array([x.q_max for x in j])
    v_max = np.array([x.v_max for x in j])
    a_max = np.array([x.a_max if x.a_max is not None else float(default_a_max(x.v_max))
                      for x in j])
    j_max = np.array([x.j_max if x.j_max is not None else float(default_j_max(a))
                      for x, a in zip(j, a_max, strict=True)])
    model, fid = dh_pinocchio_model(chain, q_min, q_max, v_max, spec.name)
    analytic = is_ortho_parallel_spherical(chain)
    if spec.solver == "spherical_wrist" and not analytic:
        raise InvalidInput(
            "solver 'spherical_wrist' needs a 6R chain with alpha = (+-90, 0, +-90, +-90, +-90,"
            " any) deg, a4 = a5 = 0 and d5 = 0", field="robot.solver")
    use_analytic = analytic and spec.solver != "numeric"
    factory = _spherical_ik_factory(chain) if use_analytic else None
    return RobotModel(
        name=spec.name,
        model=model,
        flange_frame_id=fid,
        q_min=q_min,
        q_max=q_max,
        v_max=v_max,
        a_max=a_max,
        j_max=j_max,
        controller_sign=np.array([x.controller_sign for x in j], dtype=float),
        controller_offset=np.array([x.controller_offset for x in j]),
        capsules=chain_capsules(model, fid),
        ik_solver=factory(q_min, q_max) if factory else None,
        ik_kind="spherical_wrist" if use_analytic else "numeric",
        info={"ik_factory": factory, "dh": chain, "source": "DH table"},
    )


# ---------------------------------------------------------------- entry point
def robot_model(spec: str | Path | RobotSpec | dict[str, Any]) -> RobotModel:
    """Build a :class:`RobotModel`.

    ``spec``: a built-in name (``kuka_kr8_r1620``, ``kuka_lbr_iiwa14_r820``,
    ``kuka_lbr_iiwa14_r820_media_flange``), a :class:`~cellsvc.model.robot.RobotSpec`, a
    dict of one, or a path to a ``.urdf`` (tip link "flange" or "tool0" unless a JSON spec
    names it) or a DH ``.json``. Built-ins are cached; treat the result as read-only (use
    ``with_limits`` for a modified copy).
    """
    if isinstance(spec, BuiltinRobotSpec):
        return _builtin(spec.name)
    if isinstance(spec, DHRobotSpec):
        return _dh_robot(spec)
    if isinstance(spec, URDFRobotSpec):
        from cellsvc.kinematics.urdf import urdf_robot

        return urdf_robot(spec)
    if isinstance(spec, dict):
        try:
            parsed = _SPEC_ADAPTER.validate_python(spec)
        except ValidationError as exc:
            raise InvalidInput(f"robot spec invalid: {exc.errors()[0]['msg']}",
                               field="robot", details={"errors": exc.errors(
                                   include_url=False, include_input=False,
                                   include_context=False)}) from None
        return robot_model(parsed)
    if isinstance(spec, str) and spec in BUILTIN_NAMES:
        return _builtin(spec)
    if isinstance(spec, str | Path):
        p = Path(spec)
        if p.suffix.lower() in (".urdf", ".json"):
            check_local_file("robot", "a robot file path")  # before even probing it
        if p.suffix.lower() in (".urdf", ".json") and p.is_file():
            if p.suffix.lower() == ".json":
                try:
                    data = json.loads(p.read_text())
                except json.JSONDecodeError as exc:
                    raise InvalidInput(f"{p.name}: not valid JSON ({exc})", field="robot") from exc
                return robot_model(data)
            from cellsvc.kinematics.urdf import guess_tip_link

            text = p.read_text()
            return robot_model(URDFRobotSpec(name=p.stem[:64] or "urdf", urdf=text,
                                             tip_link=guess_tip_link(text)))
        if isinstance(spec, str) and not p.suffix:
            return _builtin(spec)
        raise InvalidInput(f"robot file not found or not .urdf/.json: {spec}", field="robot")
    raise InvalidInput(f"unsupported robot spec type {type(spec).__name__}", field="robot")
