"""Custom robots: DH tables (numpy DH model vs pinocchio model vs a URDF written from the
table), analytic IK for generic ortho-parallel spherical-wrist DH robots, numeric fallback,
URDF import incl. the KUKA-convention controller mapping, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from cellsvc.errors import InvalidInput
from cellsvc.kinematics import robot_model
from cellsvc.kinematics.builtins import KR8_DH, KR8_Q_MAX, KR8_Q_MIN, KR8_V_MAX
from cellsvc.kinematics.dh import DHChain, dh_fk, dh_to_urdf
from cellsvc.model.robot import DHJoint, DHRobotSpec, URDFRobotSpec

DEG = np.pi / 180
KR8 = robot_model("kuka_kr8_r1620")
IIWA = robot_model("kuka_lbr_iiwa14_r820")


def _spec_from_chain(chain: DHChain, q_min: np.ndarray, q_max: np.ndarray, name: str,
                     solver: str = "auto") -> DHRobotSpec:
    return DHRobotSpec(
        name=name,
        joints=[DHJoint(d=chain.d[i], a=chain.a[i], alpha=chain.alpha[i],
                        theta_offset=chain.theta_offset[i], q_min=q_min[i], q_max=q_max[i],
                        v_max=1.0) for i in range(chain.dof)],
        flange=chain.flange,
        solver=solver,  # type: ignore[arg-type]
    )


def _urdf_robot(text: str, tip: str = "flange", **kw: object) -> object:
    return robot_model(URDFRobotSpec(name="u", urdf=text, tip_link=tip, **kw))  # type: ignore[arg-type]


# ------------------------------------------------------------------------ DH vs pin vs URDF
def test_kr8_dh_table_pinocchio_and_urdf_agree() -> None:
    Q = np.random.default_rng(0).uniform(KR8_Q_MIN, KR8_Q_MAX, size=(300, 6))
    H_dh = dh_fk(KR8_DH, Q)
    urdf = dh_to_urdf(KR8_DH, KR8_Q_MIN, KR8_Q_MAX, KR8_V_MAX, "kr8_from_dh")
    r_urdf = _urdf_robot(urdf)
    np.testing.assert_allclose(KR8.fk_batch(Q), H_dh, atol=1e-12)
    np.testing.assert_allclose(r_urdf.fk_batch(Q), H_dh, atol=1e-12)  # type: ignore[attr-defined]


def _random_chain(draw_vals: list[float], signs: list[int], a6: float = 0.0,
                  alpha6: float = 0.0, o6: float = 0.0) -> DHChain:
    a1, a2, a3, d1, d2, d3, d4, d6, o2, o3 = draw_vals
    s1, s3, s4, s5 = signs
    return DHChain(
        d=np.array([d1, d2, d3, d4, 0.0, d6]),
        a=np.array([a1, a2, a3, 0.0, 0.0, a6]),
        alpha=np.array([s1 * 90, 0, s3 * 90, s4 * 90, s5 * 90, 0]) * DEG
        + np.array([0, 0, 0, 0, 0, alpha6]),
        theta_offset=np.array([0.0, o2, o3, 0.0, 0.0, o6]),
        flange=np.array([[0.0, 0, 1, 0.01], [0, -1, 0, 0], [1, 0, 0, 0.02], [0, 0, 0, 1]]),
    )


VALS = st.tuples(
    st.floats(0.0, 0.3), st.floats(0.3, 1.0), st.floats(-0.2, 0.2), st.floats(0.2, 0.7),
    st.floats(-0.15, 0.15), st.floats(-0.15, 0.15), st.floats(0.3, 1.0), st.floats(0.0, 0.2),
    st.floats(-3.0, 3.0), st.floats(-3.0, 3.0),
)
SIGNS = st.tuples(*[st.sampled_from([-1, 1])] * 4)
Q_MIN = np.array([-170, -150, -150, -200, -125, -360]) * DEG
Q_MAX = np.array([170, 150, 150, 200, 125, 360]) * DEG


@settings(deadline=None, max_examples=100, derandomize=True)
@given(VALS, SIGNS, st.tuples(st.floats(-0.05, 0.05), st.floats(-3.0, 3.0),
                              st.floats(-3.0, 3.0)), st.integers(0, 2**31 - 1))
def test_generic_spherical_dh_robot_ik_sound_and_complete(vals: tuple, signs: tuple,
                                                          tail: tuple, seed: int) -> None:
    chain = _random_chain(list(vals), list(signs), *tail)
    spec = _spec_from_chain(chain, Q_MIN, Q_MAX, "generic")
    r = robot_model(spec)
    assert r.ik_kind == "spherical_wrist"
    Q = np.random.default_rng(seed).uniform(Q_MIN, Q_MAX, size=(60, 6))
    # DH model == pinocchio model == URDF written from the table
    H = r.fk_batch(Q)
    np.testing.assert_allclose(H, dh_fk(chain, Q), atol=1e-12)
    ru = _urdf_robot(dh_to_urdf(chain, Q_MIN, Q_MAX, np.ones(6), "g"))
    np.testing.assert_allclose(ru.fk_batch(Q), H, atol=1e-12)  # type: ignore[attr-defined]
    sols = r.ik_batch(H)
    for q, h, s in zip(Q, H, sols, strict=True):
        assert len(s) > 0
        assert np.abs(r.fk_batch(s) - h).max() < 1e-9
        sing = r.singularity(q)["sigma_min"]
        if sing > 1e-4:  # off singularities the solution set is finite and must contain q
            assert np.min(np.max(np.abs(s - q), axis=1)) < 1e-7


def test_dh_controller_sign_and_offset() -> None:
    chain = _random_chain([0.1, 0.6, 0.02, 0.4, 0.0, 0.0, 0.6, 0.08, 0.0, -np.pi / 2],
                          [-1, -1, 1, -1])
    spec = _spec_from_chain(chain, Q_MIN, Q_MAX, "signs")
    joints = [j.model_copy(update={"controller_sign": -1, "controller_offset": 0.1 * i})
              for i, j in enumerate(spec.joints)]
    r = robot_model(spec.model_copy(update={"joints": joints}))
    q = np.linspace(-0.5, 0.5, 6)
    a = r.to_controller(q)
    np.testing.assert_allclose(a, np.degrees(-q + 0.1 * np.arange(6)))
    np.testing.assert_allclose(r.from_controller(a), q, atol=1e-12)


def test_non_spherical_dh_uses_numeric_fallback() -> None:
    chain = DHChain(d=np.array([0.3, 0.0, 0.0, 0.4, 0.1, 0.1]),
                    a=np.array([0.1, 0.5, 0.1, 0.05, 0.05, 0.0]),
                    alpha=np.array([90, 0, 90, -90, 90, 0]) * DEG,
                    theta_offset=np.zeros(6))
    r = robot_model(_spec_from_chain(chain, Q_MIN / 2, Q_MAX / 2, "odd"))
    assert r.ik_kind == "numeric" and not r.has_analytic_ik
    q = np.array([0.3, -0.4, 0.5, 0.2, -0.6, 0.1])
    sols = r.ik(r.fk(q))
    assert len(sols) >= 1
    assert np.abs(r.fk_batch(sols) - r.fk(q)).max() < 1e-8
    # deterministic
    np.testing.assert_array_equal(sols, r.ik(r.fk(q)))
    with pytest.raises(InvalidInput):
        robot_model(_spec_from_chain(chain, Q_MIN, Q_MAX, "odd", solver="spherical_wrist"))


# ------------------------------------------------------------------------ URDF import
KR8_URDF = """<?xml version="1.0"?>
<robot name="kr8_kuka_convention">
  <link name="base_link"/>
  <link name="link_1"/><link name="link_2"/><link name="link_3"/>
  <link name="link_4"/><link name="link_5"/><link name="link_6"/>
  <link name="flange"/><link name="tool0"/>
  <joint name="joint_a1" type="revolute"><parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0.450" rpy="0 0 0"/><axis xyz="0 0 -1"/>
    <limit lower="-2.9670597" upper="2.9670597" effort="0" velocity="3.8397244"/></joint>
  <joint name="joint_a2" type="revolute"><parent link="link_1"/><child link="link_2"/>
    <origin xyz="0.150 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.2288591" upper="1.1344640" effort="0" velocity="3.6651914"/></joint>
  <joint name="joint_a3" type="revolute"><parent link="link_2"/><child link="link_3"/>
    <origin xyz="0.810 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.3911011" upper="2.8448866" effort="0" velocity="4.7123890"/></joint>
  <joint name="joint_a4" type="revolute"><parent link="link_3"/><child link="link_4"/>
    <origin xyz="0 0 0.020" rpy="0 0 0"/><axis xyz="-1 0 0"/>
    <limit lower="-3.2288591" upper="3.2288591" effort="0" velocity="6.6497044"/></joint>
  <joint name="joint_a5" type="revolute"><parent link="link_4"/><child link="link_5"/>
    <origin xyz="0.660 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0943951" upper="2.0943951" effort="0" velocity="5.4279739"/></joint>
  <joint name="joint_a6" type="revolute"><parent link="link_5"/><child link="link_6"/>
    <origin xyz="0.080 0 0" rpy="0 0 0"/><axis xyz="-1 0 0"/>
    <limit lower="-6.1086524" upper="6.1086524" effort="0" velocity="8.5870199"/></joint>
  <joint name="joint_a6-flange" type="fixed"><parent link="link_6"/><child link="flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/></joint>
  <joint name="flange-tool0" type="fixed"><parent link="flange"/><child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/></joint>
</robot>
"""


def test_kr8_controller_mapping_against_kuka_convention_urdf() -> None:
    """The KUKA-convention description (ROS-Industrial KR CYBERTECH nano chain with the
    0.81 m upper arm) with q = A1..A6 gives the same flange as the built-in with the same
    values: the built-in's model values ARE controller values."""
    ru = _urdf_robot(KR8_URDF)
    Q = np.random.default_rng(5).uniform(KR8.q_min, KR8.q_max, size=(200, 6))
    np.testing.assert_allclose(ru.fk_batch(Q), KR8.fk_batch(Q), atol=1e-12)  # type: ignore[attr-defined]
    np.testing.assert_allclose(ru.q_min, KR8.q_min, atol=1e-6)  # type: ignore[attr-defined]
    np.testing.assert_allclose(KR8.to_controller(Q), np.degrees(Q))
    # the thesis DH counts A1, A4, A6 the other way: q_DH = diag(-1,1,1,-1,1,-1) A
    naive = DHChain(KR8_DH.d, KR8_DH.a, KR8_DH.alpha, KR8_DH.theta_offset,
                    flange=KR8_DH.flange)
    S = np.array([-1, 1, 1, -1, 1, -1])
    np.testing.assert_allclose(dh_fk(naive, Q * S), ru.fk_batch(Q), atol=1e-12)  # type: ignore[attr-defined]
    # tool0 (z along the flange normal, ROS convention) differs from the KRC flange frame
    rt = _urdf_robot(KR8_URDF, tip="tool0")
    H_E_tool0 = np.linalg.inv(KR8.fk(Q[0])) @ rt.fk(Q[0])  # type: ignore[attr-defined]
    np.testing.assert_allclose(H_E_tool0[:3, 2], [1, 0, 0], atol=1e-9)


IIWA_DRAKE_STYLE = """<robot name="iiwa14_drake_style">
  <link name="base"/><link name="iiwa_link_0"/>
  <link name="iiwa_link_1"/><link name="iiwa_link_2"/><link name="iiwa_link_3"/>
  <link name="iiwa_link_4"/><link name="iiwa_link_5"/><link name="iiwa_link_6"/>
  <link name="iiwa_link_7"/><link name="iiwa_link_ee_kuka"/>
  <joint name="iiwa_base_joint" type="fixed"><parent link="base"/><child link="iiwa_link_0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/></joint>
  <joint name="iiwa_joint_1" type="revolute"><parent link="iiwa_link_0"/>
    <child link="iiwa_link_1"/><origin xyz="0 0 0.1575" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.96706" upper="2.96706" effort="300" velocity="1.48353"/></joint>
  <joint name="iiwa_joint_2" type="revolute"><parent link="iiwa_link_1"/>
    <child link="iiwa_link_2"/><origin xyz="0 0 0.2025"
      rpy="1.5707963267948966 0 3.141592653589793"/>
    <axis xyz="0 0 1"/><limit lower="-2.0944" upper="2.0944" effort="300"
      velocity="1.48353"/></joint>
  <joint name="iiwa_joint_3" type="revolute"><parent link="iiwa_link_2"/>
    <child link="iiwa_link_3"/><origin xyz="0 0.2045 0"
      rpy="1.5707963267948966 0 3.141592653589793"/>
    <axis xyz="0 0 1"/><limit lower="-2.96706" upper="2.96706" effort="300"
      velocity="1.74533"/></joint>
  <joint name="iiwa_joint_4" type="revolute"><parent link="iiwa_link_3"/>
    <child link="iiwa_link_4"/><origin xyz="0 0 0.2155" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-2.0944" upper="2.0944" effort="300" velocity="1.309"/></joint>
  <joint name="iiwa_joint_5" type="revolute"><parent link="iiwa_link_4"/>
    <child link="iiwa_link_5"/><origin xyz="0 0.1845 0"
      rpy="-1.5707963267948966 3.141592653589793 0"/>
    <axis xyz="0 0 1"/><limit lower="-2.96706" upper="2.96706" effort="300"
      velocity="2.26893"/></joint>
  <joint name="iiwa_joint_6" type="revolute"><parent link="iiwa_link_5"/>
    <child link="iiwa_link_6"/><origin xyz="0 0 0.2155" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-2.0944" upper="2.0944" effort="300"
      velocity="2.35619"/></joint>
  <joint name="iiwa_joint_7" type="revolute"><parent link="iiwa_link_6"/>
    <child link="iiwa_link_7"/><origin xyz="0 0.081 0"
      rpy="-1.5707963267948966 3.141592653589793 0"/>
    <axis xyz="0 0 1"/><limit lower="-3.05433" upper="3.05433" effort="300"
      velocity="2.35619"/></joint>
  <joint name="iiwa_joint_ee" type="fixed"><parent link="iiwa_link_7"/>
    <child link="iiwa_link_ee_kuka"/><origin xyz="0 0 0.045"
      rpy="3.141592653589793 3.141592653589793 3.141592653589793"/></joint>
</robot>
"""


def test_iiwa_controller_mapping_against_drake_style_urdf() -> None:
    ru = _urdf_robot(IIWA_DRAKE_STYLE, tip="iiwa_link_ee_kuka")
    assert ru.dof == 7  # type: ignore[attr-defined]
    Q = np.random.default_rng(6).uniform(IIWA.q_min, IIWA.q_max, size=(200, 7))
    np.testing.assert_allclose(ru.fk_batch(Q), IIWA.fk_batch(Q), atol=1e-12)  # type: ignore[attr-defined]
    np.testing.assert_allclose(IIWA.to_controller(Q), np.degrees(Q))
    media = robot_model("kuka_lbr_iiwa14_r820_media_flange")
    H_std = IIWA.fk(Q[0])
    H_med = media.fk(Q[0])
    np.testing.assert_allclose(np.linalg.inv(H_std) @ H_med,
                               [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.026], [0, 0, 0, 1]],
                               atol=1e-12)


def test_urdf_prismatic_and_base_link() -> None:
    text = """<robot name="lin">
      <link name="world"/><link name="base"/><link name="slide"/><link name="arm"/>
      <link name="tip"/><link name="other"/>
      <joint name="fix" type="fixed"><parent link="world"/><child link="base"/>
        <origin xyz="1 0 0" rpy="0 0 0"/></joint>
      <joint name="p" type="prismatic"><parent link="base"/><child link="slide"/>
        <origin xyz="0 0 0.5" rpy="0 0 0"/><axis xyz="1 0 0"/>
        <limit lower="-0.5" upper="0.5" effort="1" velocity="0.5"/></joint>
      <joint name="r" type="revolute"><parent link="slide"/><child link="arm"/>
        <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="t" type="fixed"><parent link="arm"/><child link="tip"/>
        <origin xyz="0.3 0 0" rpy="0 0 0"/></joint>
      <joint name="side" type="revolute"><parent link="base"/><child link="other"/>
        <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
    </robot>"""
    r = _urdf_robot(text, tip="tip", base_link="base")
    assert r.dof == 2  # type: ignore[attr-defined]
    H = r.fk(np.array([0.2, np.pi / 2]))  # type: ignore[attr-defined]
    np.testing.assert_allclose(H[:3, 3], [0.2, 0.3, 0.5], atol=1e-12)
    np.testing.assert_allclose(r.to_controller(np.array([0.2, np.pi / 2])), [200.0, 90.0])  # type: ignore[attr-defined]
    np.testing.assert_allclose(r.from_controller(np.array([200.0, 90.0])), [0.2, np.pi / 2])  # type: ignore[attr-defined]
    rw = _urdf_robot(text, tip="tip")  # root = world: base is 1 m along x
    np.testing.assert_allclose(rw.fk(np.array([0.2, np.pi / 2]))[:3, 3], [1.2, 0.3, 0.5],  # type: ignore[attr-defined]
                               atol=1e-12)


def _one_joint(jtype: str, limit: bool = True) -> str:
    lim = '<limit lower="-1" upper="1" effort="1" velocity="1"/>' if limit else ""
    return f"""<robot name="x"><link name="a"/><link name="b"/>
      <joint name="j" type="{jtype}"><parent link="a"/><child link="b"/>
      <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>{lim}</joint></robot>"""


@pytest.mark.parametrize("jtype", ["floating", "planar", "continuous"])
def test_urdf_unsupported_joint_types(jtype: str) -> None:
    with pytest.raises(InvalidInput) as e:
        _urdf_robot(_one_joint(jtype), tip="b")
    assert "unsupported" in e.value.message and e.value.field.startswith("robot.urdf")


def test_urdf_bad_inputs() -> None:
    with pytest.raises(InvalidInput) as e:
        _urdf_robot(_one_joint("revolute"), tip="nope")
    assert e.value.field == "robot.tip_link"
    # Malformed XML is refused when the spec is built (cellsvc.validation.check_xml), so the
    # API answers 422 at creation instead of a job failing later.
    with pytest.raises(ValidationError, match="well-formed"):
        _urdf_robot("<robot><link name='a'>", tip="a")
    with pytest.raises(InvalidInput):
        _urdf_robot(_one_joint("revolute", limit=False), tip="b")
    r = _urdf_robot(_one_joint("revolute"), tip="b")
    assert r.dof == 1  # type: ignore[attr-defined]


def test_robot_model_from_files_and_dicts(tmp_path: Path) -> None:
    p = tmp_path / "kr8.urdf"
    p.write_text(KR8_URDF)
    r = robot_model(p)
    q = np.array([0.1, -1.0, 1.2, 0.3, 0.4, 0.5])
    np.testing.assert_allclose(r.fk(q), KR8.fk(q), atol=1e-12)
    spec = _spec_from_chain(KR8_DH, KR8_Q_MIN, KR8_Q_MAX, "dh")
    j = tmp_path / "robot.json"
    j.write_text(spec.model_dump_json())
    rd = robot_model(str(j))
    assert rd.ik_kind == "spherical_wrist"
    rdict = robot_model(json.loads(spec.model_dump_json()))
    np.testing.assert_allclose(rdict.fk(q), rd.fk(q))
    with pytest.raises(InvalidInput):
        robot_model({"kind": "dh", "name": "x", "joints": []})
    with pytest.raises(InvalidInput):
        robot_model(tmp_path / "missing.urdf")


def test_with_limits_restricts_ik() -> None:
    q = np.array([0.2, -1.2, 1.5, 0.3, 0.6, 0.1])
    qmax = KR8.q_max.copy()
    qmax[2] = 60 * DEG  # thesis 4.3: A3 limited to 60 deg by the floor and energy chain
    r = KR8.with_limits(q_max=qmax)
    s_all, s_lim = KR8.ik(KR8.fk(q)), r.ik(KR8.fk(q))
    assert len(s_lim) < len(s_all)
    assert np.all(s_lim[:, 2] <= qmax[2] + 1e-12)
    np.testing.assert_allclose(sorted(map(tuple, s_lim)),
                               sorted(map(tuple, s_all[s_all[:, 2] <= qmax[2]])))
    with pytest.raises(InvalidInput):
        KR8.with_limits(v_max=-np.ones(6))
    with pytest.raises(InvalidInput):
        KR8.with_limits(v_max=np.ones(5))


def test_urdf_robot_numeric_ik_finds_subset_of_analytic() -> None:
    """A URDF robot gets the numeric fallback: sound, deterministic, a subset of the
    analytic solutions of the same kinematics (incomplete by design)."""
    ru = _urdf_robot(KR8_URDF)
    assert ru.ik_kind == "numeric" and ru.collision_capsules  # type: ignore[attr-defined]
    q = np.array([0.4, -1.3, 1.1, 0.6, 0.8, -0.5])
    H = KR8.fk(q)
    num = ru.ik(H)  # type: ignore[attr-defined]
    ana = KR8.ik(H)
    assert 1 <= len(num) <= len(ana)
    for s in num:
        assert np.min(np.max(np.abs(ana - s), axis=1)) < 1e-6
