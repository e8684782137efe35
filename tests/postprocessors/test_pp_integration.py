"""Post-processors on trajectories from the real timing module (TOPPRA + Ruckig)."""

from __future__ import annotations

import numpy as np
import pytest

from cellsvc.kinematics import robot_model
from cellsvc.timing.parametrize import time_parametrize
from postprocessors import krl_check, parse, render_with_report
from tests.postprocessors.helpers import IIWA, KR8, cell_for


@pytest.mark.parametrize("robot,target", [(KR8, "kuka_krl"), (IIWA, "kuka_sunrise")])
def test_timed_plan_roundtrip(robot, target):
    r = robot_model(robot)
    cell = cell_for(robot)
    s = np.linspace(0, 1, 200)[:, None]
    q0 = (r.q_min + r.q_max) / 2
    q = q0 + 0.4 * s
    tr = time_parametrize(q, cell=cell, home=q0 - 0.2)
    files, rep = render_with_report(target, tr, cell=cell, robot_model=r, job_id="it-1")
    p = parse(target, files)
    if target == "kuka_krl":
        assert krl_check.check(files) == []
        # judged by the controller model: the written program takes the planned time
        c = rep["controller"]
        # speeds never above plan (issue 23): the joint form runs behind where it accelerates
        assert 0.97 <= c["duration_ratio"] <= 1.20
        assert c["process_speed_ratio_max"] <= 1.02 and c["process_stops"] == 0
    else:
        assert p.replay_duration(r.v_max) == pytest.approx(tr.duration, rel=0.02)
    assert [sg["kind"] for sg in p.segments] == [sg.kind for sg in tr.segments]
    assert np.allclose(p.points_deg[0], np.degrees(tr.q[0]), atol=1e-4)
    assert np.allclose(p.points_deg[-1], np.degrees(tr.q[-1]), atol=1e-4)
