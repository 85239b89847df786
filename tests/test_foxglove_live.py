"""``skillcell foxglove`` serves the cell live over the Foxglove WebSocket protocol: a real
WebSocket client (``websockets``) on loopback subscribes to ``/tf`` and ``/scene`` and gets the
arm's, fixtures' and objects' frames, down-sampled from the driver's 1 kHz states, and the scene's
meshes as assets; nothing but those meshes is served. Driver and server are processes on zenoh
over loopback (the test's session stands where the kernel listens), PyBullet DIRECT."""

from __future__ import annotations

import asyncio
import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import pytest
import zenoh
from loopback import end, free_port, task1_on_free_port, wait_for

from skillcell.bus.foxglove import SCENE_TOPIC, TF_TOPIC
from skillcell.bus.foxglove_live import ASSETS, TF_HZ, FoxgloveLive
from skillcell.bus.keys import Keys
from skillcell.bus.session import zenoh_config
from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.schema import schema

pytestmark = pytest.mark.realtime

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")
PROTOCOL = "foxglove.sdk.v1"
MESSAGE, ASSET = 0x01, 0x04  # the server's binary opcodes
MEASURE_S = 5.0


def _spawn(tmp: Path, role: str, *args: str) -> subprocess.Popen:
    with open(tmp / f"{role}.out", "w") as out:
        return subprocess.Popen([sys.executable, "-m", "skillcell", role, *args], stdout=out,
                                stderr=subprocess.STDOUT)


def _cpu_s(pid: int) -> float:
    """CPU time (user and system, s) process ``pid`` has taken so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def _watch(url: str, seconds: float) -> dict:
    """Subscribe to every channel for ``seconds`` and ask for two assets: what came."""
    got: dict = {"frames": [], "scenes": [], "assets": {}}
    async with websockets.connect(url, subprotocols=[PROTOCOL], max_size=2**24) as ws:
        got["subprotocol"], channels = ws.subprotocol, {}
        while len(channels) < 2:
            message = json.loads(await ws.recv())
            if message["op"] == "serverInfo":
                got["capabilities"] = message["capabilities"]
            elif message["op"] == "advertise":
                channels |= {c["topic"]: c for c in message["channels"]}
        got["channels"] = channels
        subs = {1: "frames", 2: "scenes"}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": channels[TF_TOPIC]["id"]},
            {"id": 2, "channelId": channels[SCENE_TOPIC]["id"]}]}))
        start, asked = time.monotonic(), False
        while time.monotonic() - start < seconds:
            data = await ws.recv()
            if not isinstance(data, bytes):
                continue
            if data[0] == MESSAGE:
                sub, _ = struct.unpack_from("<IQ", data, 1)
                got[subs[sub]].append((time.monotonic(), json.loads(data[13:])))
            if data[0] == ASSET:
                request, status, length = struct.unpack_from("<IBI", data, 1)
                got["assets"][request] = (status, data[10 + length:])
            if got["scenes"] and not asked:   # ask once the scene named its meshes
                asked = True
                models = [m["url"] for e in got["scenes"][0][1]["entities"] for m in e["models"]]
                for request, uri in ((10, models[0]), (11, ASSETS + "../panda.urdf"),
                                     (12, "file:///etc/passwd")):
                    await ws.send(json.dumps({"op": "fetchAsset", "uri": uri,
                                              "requestId": request}))
        got["seconds"] = time.monotonic() - start
    return got


def test_the_server_never_loads_the_simulator():
    code = ("import sys, skillcell.bus.foxglove_live; "
            "assert 'pybullet' not in sys.modules, 'pybullet loaded'")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.slow
def test_a_websocket_client_gets_the_cells_frames_live(tmp_path):
    path = task1_on_free_port(tmp_path)
    cell, port = load_cell(path), free_port()
    with zenoh.open(zenoh_config(cell, "kernel")) as hub:
        states: list[int] = []
        sub = hub.declare_subscriber(Keys(cell.name).state, lambda s: states.append(1))
        procs = [_spawn(tmp_path, "driver", str(path)),
                 _spawn(tmp_path, "foxglove", str(path), "--port", str(port))]
        try:
            wait_for(lambda: len(states) > 100, 60, "states from the driver", poll=0.1)
            wait_for(lambda: "on ws://" in (tmp_path / "foxglove.out").read_text(), 30,
                     "the Foxglove server", poll=0.1)
            cpu, n = _cpu_s(procs[1].pid), len(states)
            got = asyncio.run(_watch(f"ws://127.0.0.1:{port}", MEASURE_S))
            cpu, n = _cpu_s(procs[1].pid) - cpu, len(states) - n
            with pytest.raises(SkillcellError, match="cannot serve Foxglove"):
                FoxgloveLive(cell, port=port)   # the port is taken
        finally:
            sub.undeclare()
            for p in reversed(procs):
                end(p)
    assert got["subprotocol"] == PROTOCOL and "assets" in got["capabilities"]
    kinds = {t: (c["schemaName"], c["encoding"], c["schemaEncoding"])
             for t, c in got["channels"].items()}
    assert kinds == {TF_TOPIC: ("foxglove.FrameTransforms", "json", "jsonschema"),
                     SCENE_TOPIC: ("foxglove.SceneUpdate", "json", "jsonschema")}
    frames, scenes = got["frames"], got["scenes"]
    rate = (len(frames) - 1) / (frames[-1][0] - frames[0][0])
    print(f"/tf at {rate:.1f} Hz ({len(frames)} in {got['seconds']:.1f} s) from "
          f"{n / got['seconds']:.0f} states/s; /scene {len(scenes)}; "
          f"server CPU {100 * cpu / got['seconds']:.0f} %")
    assert 0.8 * TF_HZ <= rate <= 1.1 * TF_HZ, rate
    last = frames[-1][1]
    jsonschema.validate(last, schema("foxglove.FrameTransforms"))
    children = {f["child_frame_id"] for f in last["transforms"]}
    assert {"panda_link0", "panda_link7", "panda_hand", "panda_leftfinger"} <= children
    assert set(cell.objects) | set(cell.fixtures) <= children
    assert 3 <= len(scenes) <= MEASURE_S + 2
    jsonschema.validate(scenes[0][1], schema("foxglove.SceneUpdate"))
    status, mesh = got["assets"][10]
    assert status == 0 and b"\nv " in mesh[:4000]   # an OBJ file's vertices
    assert got["assets"][11][0] == 1 and got["assets"][12][0] == 1   # not served
