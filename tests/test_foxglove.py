"""Execution logs carry the cell in Foxglove's well-known schemas: the frames and shapes are valid
``foxglove.FrameTransforms`` and ``foxglove.SceneUpdate`` messages, the arm's frames are where
the kinematics put them, the recorder writes them down-sampled beside the bus's own channels
(real zenoh session on loopback), and a replay leaves them out."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import jsonschema
import numpy as np
import zenoh
from mcap.reader import make_reader

from skillcell.bus.foxglove import SCENE_TOPIC, TF_TOPIC, FoxgloveScene
from skillcell.bus.keys import Keys
from skillcell.bus.log import TF_HZ, BusRecorder, replay
from skillcell.config import load_cell
from skillcell.execution.kinematics import ArmKinematics
from skillcell.schema import schema

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
LETTER = [0.5, 0.05, 0.09, 0, 0, 0, 1.0]


def _state(seq: int, joints: np.ndarray) -> dict:
    return {"seq": seq, "t": seq / 1000, "joints": joints.tolist(), "ee": [0, 0, 0.5, 0, 0, 0, 1],
            "gripper": 0.04, "gripper_command": 0.04, "grasped": False,
            "objects": {"letter": LETTER}, "stopped": False}


def test_the_frames_and_shapes_are_foxglove_messages_where_the_kinematics_put_the_arm():
    scene = FoxgloveScene(CELL)
    q = np.asarray(CELL.robot.home, float) + 0.1
    frames = json.loads(scene.transforms(_state(0, q), 1_500_000_123))
    shapes = json.loads(scene.scene(1_500_000_123))
    jsonschema.validate(frames, schema("foxglove.FrameTransforms"))
    jsonschema.validate(shapes, schema("foxglove.SceneUpdate"))
    by_child = {f["child_frame_id"]: f for f in frames["transforms"]}
    assert set(by_child) >= {"panda_link7", "panda_hand", "table", "platform", "letter"}
    assert by_child["letter"]["translation"] == dict(zip("xyz", LETTER[:3], strict=True))
    hand = by_child["panda_hand"]["translation"]
    grasp = ArmKinematics(CELL.robot).fk(q)   # the grasp target sits 10.34 cm along the hand's z
    assert np.linalg.norm(np.subtract([hand[k] for k in "xyz"], grasp[:3])) < 0.11
    assert frames["transforms"][0]["timestamp"] == {"sec": 1, "nsec": 500_000_123}
    letter = next(e for e in shapes["entities"] if e["id"] == "letter")
    assert letter["frame_locked"] and len(letter["cubes"]) == len(CELL.objects["letter"].parts)
    models = [m for e in shapes["entities"] for m in e["models"]]
    assert models and all(m["url"].startswith("file://") and Path(m["url"][7:]).is_file()
                          for m in models)


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_recorder_writes_them_down_sampled_and_a_replay_leaves_them_out(tmp_path):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{_port()}"]))
    keys, path, n = Keys(CELL.name), tmp_path / "log.mcap", 600
    with zenoh.open(conf) as session:
        recorder = BusRecorder(session, CELL.name, path, FoxgloveScene(CELL))
        pub = session.declare_publisher(keys.state)
        start = time.monotonic()
        for seq in range(n):
            pub.put(json.dumps(_state(seq, np.asarray(CELL.robot.home, float))))
            time.sleep(0.001)
        elapsed = time.monotonic() - start
        time.sleep(0.3)
        pub.undeclare()
        recorder.close()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        counts = summary.statistics.channel_message_counts
        names = {t: summary.schemas[topics[t].schema_id].name for t in (TF_TOPIC, SCENE_TOPIC)}
    assert names == {TF_TOPIC: "foxglove.FrameTransforms", SCENE_TOPIC: "foxglove.SceneUpdate"}
    assert all(topics[t].message_encoding == "json" for t in (TF_TOPIC, SCENE_TOPIC))
    assert counts[topics[keys.state].id] == n
    assert 0.5 * elapsed * TF_HZ <= counts[topics[TF_TOPIC].id] <= elapsed * TF_HZ + 2
    assert counts[topics[SCENE_TOPIC].id] >= 1
    sent: list[str] = []
    assert replay(path, lambda key, _: sent.append(key), speed=0)[0] == n
    assert set(sent) == {keys.state}


def test_a_recording_is_written_for_foxglove_demonstration_after_demonstration(tmp_path, capsys):
    from skillcell import cli
    from skillcell.demonstrations import read_demonstrations
    recording = ROOT / "cells" / "demos" / "scrabble-task1.mcap"
    out = tmp_path / "pi_st.scene.mcap"
    assert cli.main(["log", "scene", str(recording), "--skill", "Pi_St", "--out", str(out)]) == 0
    demos = read_demonstrations(recording, skill="Pi_St")
    with open(out, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "skillcell-scene"
        seen: dict[str, list] = {}
        for sch, channel, message in reader.iter_messages():
            body = json.loads(message.data)
            if sch.name != "foxglove.Log":
                jsonschema.validate(body, schema(sch.name))
            seen.setdefault(channel.topic, []).append((message.log_time, body))
    starts = [t for t, _ in seen["/demonstration"]]
    assert len(starts) == len(demos) == len(set(starts)) and starts == sorted(starts)
    assert [b["message"].split(" demonstration ")[0] for _, b in seen["/demonstration"]] == [
        "Pi_St"] * len(demos)
    for d, t0, t1 in zip(demos, starts, [*starts[1:], None], strict=True):
        frames = [(t, b) for t, b in seen[TF_TOPIC] if t >= t0 and (t1 is None or t < t1)]
        assert (len(d.t) - 1) / d.t[-1] < TF_HZ and len(frames) == len(d.t)   # every sample
        first = {f["child_frame_id"]: f for f in frames[0][1]["transforms"]}
        assert np.allclose([first["letter"]["translation"][k] for k in "xyz"], d.poses["letter"][0][:3])
        assert any(t0 <= t < (t1 or t0 + 10**12) for t, _ in seen[SCENE_TOPIC])
    assert f"{len(demos)} demonstrations of scrabble-task1" in capsys.readouterr().out
