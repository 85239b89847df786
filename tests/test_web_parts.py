"""The web page's parts without a cell running: the arm's link poses agree with the kinematics
the motion path uses; only meshes inside the URDF's folder are served; a page
that falls behind is dropped; a control without the right token is refused before anything is
read or sent; the server's process never loads the simulator."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from skillcell.bus.codec import decode
from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.execution.kinematics import ArmKinematics
from skillcell.execution.links import ArmPoses, urdf_meshes
from skillcell.web.controls import Controls, Refused, cell_token, pose_goal
from skillcell.web.feed import PAGE_QUEUE, Hub

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")


def test_link_poses_agree_with_the_motion_paths_kinematics():
    arm = ArmPoses(CELL, [CELL.robot.ee_link])
    kinematics = ArmKinematics(CELL.robot)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(kinematics.lower, kinematics.upper)
        ours, theirs = np.array(arm.poses(q.tolist(), 0.04)[0]), kinematics.fk(q)
        assert np.allclose(ours[:3], theirs[:3], atol=2e-5)
        assert abs(abs(np.dot(ours[3:], theirs[3:])) - 1) < 1e-4   # q and -q alike


def test_the_fingers_open_by_half_the_gap_each():
    arm = ArmPoses(CELL, ["panda_leftfinger", "panda_rightfinger"])
    for gap in (0.0, 0.04, 0.08):
        left, right = (np.array(p[:3]) for p in arm.poses(CELL.robot.home.tolist(), gap))
        assert np.linalg.norm(left - right) == pytest.approx(gap, abs=1e-4)


def test_only_meshes_inside_the_urdfs_folder_are_taken(tmp_path):
    meshes = urdf_meshes(CELL.robot.model)
    assert {m.link for m in meshes} >= {"panda_link0", "panda_link7", "panda_hand"}
    assert all(m.mesh.startswith("meshes/collision/") for m in meshes)
    (tmp_path / "arm.urdf").write_text(
        '<robot name="r"><link name="a"><collision><geometry>'
        '<mesh filename="package://../../etc/secret.obj"/></geometry></collision></link>'
        '<link name="b"><collision><geometry><mesh filename="/etc/other.obj"/></geometry>'
        '</collision></link><link name="c"><collision><origin xyz="0 0 1" rpy="0 0 0"/>'
        '<geometry><mesh filename="package://m/c.obj"/></geometry></collision></link></robot>')
    (taken,) = urdf_meshes(tmp_path / "arm.urdf")
    assert taken.link == "c" and taken.mesh == "m/c.obj" and taken.origin[2] == 1.0


def test_a_page_that_falls_behind_is_dropped_and_told():
    hub = Hub()
    slow, fast = hub.join(), hub.join()
    for k in range(PAGE_QUEUE + 1):
        hub.send({"k": k})
        fast.get_nowait()
    assert len(hub) == 1
    items = [slow.get_nowait() for _ in range(slow.qsize())]
    assert items[-1] is None and len(items) == PAGE_QUEUE   # its reader ends the stream


def test_a_control_without_the_cells_token_is_refused_before_anything_is_read():
    controls = Controls(remote=None, token="right", goals=None)   # nothing may be touched
    for token in ("", "wrong", "right" * 60):
        with pytest.raises(Refused) as refused:
            controls.act(b"not even JSON", token)
        assert refused.value.status == 403
    assert cell_token({"SKILLCELL_WEB_TOKEN": "abc"}) == ("abc", False)
    made, generated = cell_token({})
    assert generated and len(made) >= 20


def test_the_page_server_never_loads_the_simulator():
    code = ("import sys, skillcell.web.server, skillcell.web.controls, skillcell.operate; "
            "assert 'pybullet' not in sys.modules, 'pybullet loaded'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_goal_by_pose_is_the_objects_stance_turned_and_refused_outside_the_cell():
    pose = {"object": "letter", "stance": "lying", "x": 0.5, "y": 0.1, "z": 0.06, "yaw_deg": 90}
    (name, goal), = pose_goal(CELL, pose).items()
    turned = CELL.objects["letter"].orientation("lying", np.pi / 2)
    assert name == "letter" and goal[:3] == [0.5, 0.1, 0.06] and np.allclose(goal[3:], turned)
    low, high = CELL.teleop.workspace[0]
    for field, value, words in (("object", "ghost", "no such object"),
                                ("stance", "upside", "no such stance"),
                                ("x", high + 0.01, "workspace"), ("z", -5.0, "workspace")):
        with pytest.raises(Refused) as refused:
            pose_goal(CELL, pose | {field: value})
        assert refused.value.status == 400 and refused.value.field == f"/pose/{field}"
        assert words in str(refused.value) and str(value) in str(refused.value)
    head = b'{"action": "goal", "pose": {"object": "letter", "stance": "lying", "y": 0, "z": 0, '
    for rest, words in ((b'"x": null, "yaw_deg": 0}}', "field /pose/x"),   # an empty field
                        (b'"x": NaN, "yaw_deg": 0}}', "NaN"),
                        (b'"x": 0.5, "yaw_deg": 400}}', "field /pose/yaw_deg")):
        with pytest.raises(SkillcellError, match=words):
            decode(head + rest, "web-control", "/api/control")
