"""The operator's web page in a real headless Chromium (Debian's, driven by Playwright) against a
real cell: kernel, driver and ``skillcell web`` as processes on zenoh over loopback, PyBullet
DIRECT at 1 kHz. The page shows the cell's objects where the driver observes them; a control
without the token is refused and nothing moves; a goal started from the page is reached with the
GTN's highlight following the executed skills; Stop from the page holds the arm.

The tests share one cell and one page and run in file order."""

from __future__ import annotations

import http.client
import json
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from loopback import end, free_port, task1_on_free_port
from scipy.spatial.transform import Rotation
from test_bus import SAME_STANCE, SECOND, START_S

from skillcell.bus.codec import decode
from skillcell.bus.keys import Keys
from skillcell.bus.remote import Remote
from skillcell.config import load_cell

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
TOKEN = "test-token-7d1e"
STATES_KEPT = 20_000  # the last 20 s of states
pytestmark = [
    pytest.mark.slow,
    pytest.mark.realtime,
    pytest.mark.skipif(
        not shutil.which(CHROMIUM), reason=f"no {CHROMIUM} (apt-get install chromium)"
    ),
]


class WebCell:
    """A Task-1 cell on its own port (kernel and driver processes), its web page server and a
    client of the test's own that records events and states."""

    def __init__(self, tmp: Path, gtn: Path) -> None:
        self.path = task1_on_free_port(tmp)
        self.cell = load_cell(self.path)
        self.keys = Keys(self.cell.name)
        self.tmp, self.web_port = tmp, free_port()
        self.env = {**os.environ, "SKILLCELL_WEB_TOKEN": TOKEN}
        self.procs = [
            self.spawn("kernel", "--gtn", str(gtn)),
            self.spawn("driver", "--problem", str(SAME_STANCE)),
            self.spawn("web", "--gtn", str(gtn), "--port", str(self.web_port)),
        ]
        self.client = Remote(self.cell)
        self.events: list[dict] = []
        self.states: deque[dict] = deque(maxlen=STATES_KEPT)
        s = self.client.session
        self._subs = [
            s.declare_subscriber(
                self.keys.events,
                lambda smp: self.events.append(
                    decode(smp.payload.to_bytes(), "bus-event", str(smp.key_expr))
                ),
            ),
            s.declare_subscriber(
                self.keys.state, lambda smp: self.states.append(json.loads(smp.payload.to_bytes()))
            ),
        ]
        try:
            self.client.wait_for_kernel(START_S)
            self.wait_until(lambda: self.client.status()["driver"] == "alive", START_S)
            self.wait_until(self.page_served, START_S)
        except BaseException:
            self.close()
            raise

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.web_port}/"

    def spawn(self, role: str, *args: str) -> subprocess.Popen:
        with open(self.tmp / f"{role}.out", "w") as out:
            return subprocess.Popen(
                [sys.executable, "-m", "skillcell", role, str(self.path), *args],
                stdout=out,
                stderr=subprocess.STDOUT,
                env=self.env,
            )

    def page_served(self) -> bool:
        try:
            with urllib.request.urlopen(self.url + "api/scene", timeout=2) as r:
                return r.status == 200
        except OSError:
            return False

    @staticmethod
    def wait_until(ok, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not ok():
            assert time.monotonic() < deadline, f"not within {timeout} s: {ok}"
            time.sleep(0.2)

    def wait_event(self, kind: str, timeout: float, since: int = 0, **match) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for event in self.events[since:]:
                if event["kind"] == kind and all(event.get(k) == v for k, v in match.items()):
                    return event
            time.sleep(0.05)
        raise AssertionError(f"no {kind} event {match} within {timeout} s")

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.client.close()
        for p in reversed(self.procs):
            end(p)


@pytest.fixture(scope="module")
def rig(tmp_path_factory, task1_gtn_file):
    cell = WebCell(tmp_path_factory.mktemp("web"), task1_gtn_file)
    yield cell
    cell.close()


@pytest.fixture(scope="module")
def page(rig):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            tab = browser.new_page(viewport={"width": 1400, "height": 900})
            errors: list[str] = []
            tab.on("pageerror", lambda e: errors.append(str(e)))
            tab.goto(rig.url)
            tab.wait_for_function(
                "() => window.skillcell && window.skillcell.ready", timeout=30_000
            )
            tab.errors = errors
            yield tab
        finally:
            browser.close()


def _message(page) -> tuple[str, str]:
    box = page.locator("#message")
    return box.get_attribute("class"), box.inner_text()


def test_the_page_loads_and_shows_the_cells_objects(rig, page):
    page.wait_for_function("() => skillcell.lastState !== null", timeout=20_000)
    scene = page.evaluate("""() => Object.fromEntries(Object.entries(skillcell.bodies).map(
        ([name, g]) => [name, {visible: g.visible, meshes: g.children.length,
                               position: g.position.toArray()}]))""")
    assert set(scene) == set(rig.cell.objects) | set(rig.cell.fixtures)
    observed = rig.states[-1]["objects"]
    for name in rig.cell.objects:
        assert scene[name]["visible"] and scene[name]["meshes"] == len(
            rig.cell.objects[name].parts
        )
        assert np.allclose(scene[name]["position"], observed[name][:3], atol=5e-3)
        assert (
            page.locator(f'#objects li[data-object="{name}"]').inner_text().startswith(f"{name}: ")
        )
    assert page.evaluate("() => skillcell.webgl") and page.locator("#canvas canvas").count() == 1
    page.wait_for_function(
        "() => skillcell.arm.every((link) => link.children.length > 0)", timeout=20_000
    )
    drawn = page.evaluate("() => skillcell.arm.map((link) => link.name)")
    assert "panda_hand" in drawn and "panda_link4" in drawn
    nodes = page.eval_on_selector_all("#gtn .node", "ns => ns.map((n) => n.dataset.node)")
    assert {"<start>", "<end>", "Pi_Fl", "Reset"} <= set(nodes)
    page.wait_for_timeout(4500)
    rate = page.evaluate("() => skillcell.stateRate")
    assert 15 <= rate <= 30, rate  # down-sampled from 1 kHz to 25 Hz, and not falling behind
    assert "kernel idle" in page.locator("#status").inner_text()
    assert page.locator("#stop").is_visible()
    assert not page.errors, page.errors


def test_a_control_without_the_token_is_refused_and_nothing_moves(rig, page):
    mark, before = len(rig.events), rig.states[-1]["joints"]
    page.fill("#token", "")
    page.fill("#problem", str(SAME_STANCE))
    page.click("#goal")
    page.wait_for_function(
        "() => document.querySelector('#message').className.includes('refused')"
    )
    assert "token" in _message(page)[1]
    page.fill("#token", "not-the-token")
    for button in ("#pause", "#stop", "#goal"):
        page.click(button)
        page.wait_for_function(
            "() => document.querySelector('#message').textContent.includes(\"not the cell's\")"
        )
        page.evaluate("() => { document.querySelector('#message').textContent = ''; }")
    answer = page.request.post(
        rig.url + "api/control",
        data=json.dumps({"action": "stop"}),
        headers={"Content-Type": "application/json"},
    )
    assert answer.status == 403 and "token" in answer.json()["error"]
    time.sleep(2.0)
    commanded = [
        e
        for e in rig.events[mark:]
        if e["kind"] in ("goal_accepted", "paused", "stopped", "error")
    ]
    assert not commanded, commanded  # nothing reached the bus
    assert np.abs(np.subtract(rig.states[-1]["joints"], before)).max() < 1e-4
    status = rig.client.status()
    assert status["kernel"] == "idle" and status["goals"] == {"reached": 0, "failed": 0}


def _raw(rig, method: str, path: str, body: bytes | None = None, **headers: str):
    """``(status, answer)`` of one request sent as given (no path clean-up on the way)."""
    connection = http.client.HTTPConnection("127.0.0.1", rig.web_port, timeout=10)
    try:
        connection.putrequest(method, path, skip_accept_encoding=True)
        for name, value in headers.items():
            connection.putheader(name.replace("_", "-"), value)
        if body is not None and "Content_Length" not in headers:
            connection.putheader("Content-Length", str(len(body)))
        connection.endheaders(body)
        answer = connection.getresponse()
        return answer.status, answer.read()
    finally:
        connection.close()


def test_the_server_serves_only_its_files_and_refuses_malformed_controls(rig):
    mark = len(rig.events)
    for path in ("/static/../server.py", "/static/%2e%2e/server.py", "/robot/../panda.urdf",
                 "/robot/meshes/visual/link1.obj", "/etc/passwd", "/static/"):
        assert _raw(rig, "GET", path)[0] == 404, path
    assert _raw(rig, "GET", "/robot/meshes/collision/link1.obj")[0] == 200
    token = {"X_Skillcell_Token": TOKEN, "Content_Type": "application/json"}
    refused = [(b'{"action": "dance"}', "/action"), (b"{not json", "not JSON"),
               (b'{"action": "goal"}', "/problem"),
               (b'{"action": "goal", "problem": -1}', "/problem"),
               (b'{"action": "stop", "action": "goal"}', "twice"),
               (b'{"action": "pause", "extra": 1}', "extra")]
    for body, words in refused:
        status, answer = _raw(rig, "POST", "/api/control", body, **token)
        assert status == 400 and words in json.loads(answer)["error"], (body, answer)
    assert _raw(rig, "POST", "/api/control", b"x" * 5000, **token)[0] == 413
    assert _raw(rig, "POST", "/api/control", None, **token)[0] == 411
    assert _raw(rig, "POST", "/api/other", b"{}", **token)[0] == 404
    time.sleep(1.0)
    assert not [e for e in rig.events[mark:] if e["kind"] != "driver_found"]   # nothing was sent
    assert rig.client.status()["kernel"] == "idle"


def test_a_goal_from_the_page_is_reached_with_the_highlight_following_the_skills(rig, page):
    page.fill("#token", TOKEN)
    page.fill("#problem", str(SAME_STANCE))
    seen = page.evaluate("() => skillcell.highlights.length")
    mark = len(rig.events)
    page.click("#goal")
    page.wait_for_function(
        "() => document.querySelector('#message').className.includes('ok')", timeout=120_000
    )
    gid = rig.wait_event("goal_accepted", 30, since=mark)["goal"]
    assert gid in _message(page)[1]
    page.wait_for_function("() => document.querySelector('#progress').textContent.includes("
                           "'s to the goal')", timeout=60_000)
    result = rig.wait_event("goal_finished", 180, since=mark, goal=gid)
    assert result["reached"], result
    page.wait_for_function("() => skillcell.current === '<end>'", timeout=10_000)
    finished = page.evaluate("() => Date.now() / 1000")
    predicted = [p for p in page.evaluate("() => skillcell.predictions") if p["goal"] == gid]
    assert [p["skill"] for p in predicted] == result["skills"]
    for p in predicted:   # what the page said at each skill's start, against what it took
        print(f"time to the goal at {p['skill']}: predicted {p['toGoal']:.1f} s, "
              f"took {finished - p['at']:.1f} s")
    assert all(p["toGoal"] > 0 for p in predicted)
    highlights = page.evaluate("() => skillcell.highlights")[seen:]
    assert highlights == ["<start>", *result["skills"], "<end>"]
    plan = page.eval_on_selector_all("#plan li", "ls => ls.map((l) => l.textContent)")
    assert plan == [*result["skills"], "<end>"]  # every decision of the goal, in order
    assert page.locator("#decision").get_attribute("data-skill") == "<end>"
    assert "score" in page.locator("#decision").inner_text()
    chosen = page.eval_on_selector_all("#gtn .edge.chosen", "es => es.map((e) => e.dataset.to)")
    assert chosen == ["<end>"]
    assert f"{result['skills'][-1]} -> <end>" in page.locator("#explain").inner_text()
    events = page.eval_on_selector_all('#events li[data-kind="skill_finished"]',
                                       "ls => ls.map((l) => l.textContent)")
    assert events and all(" latency " in e for e in events)   # what each skill waited for
    assert not page.errors, page.errors


def _fill_pose(page, pose: dict) -> None:
    page.select_option("#pose-object", pose["object"])
    page.select_option("#pose-stance", pose["stance"])
    for field in ("x", "y", "z"):
        page.fill(f"#pose-{field}", str(pose[field]))
    page.fill("#pose-yaw", str(pose["yaw_deg"]))


def test_a_goal_by_an_objects_pose_is_checked_sent_and_reached(rig, page):
    letter = rig.states[-1]["objects"]["letter"]   # lying where the problem's goal left it
    turn = Rotation.from_quat(letter[3:]) * Rotation.from_quat(
        rig.cell.objects["letter"].stances["lying"]).inv()
    yaw = round(float(np.degrees(turn.as_euler("xyz")[2])) + 90) % 360 - 180
    target = {"object": "letter", "stance": "lying", "x": 0.48, "y": 0.06,
              "z": round(letter[2], 4), "yaw_deg": yaw}
    options = page.eval_on_selector_all("#pose-stance option", "os => os.map((o) => o.value)")
    assert options == list(rig.cell.objects["letter"].stances)
    mark = len(rig.events)
    high = rig.cell.teleop.workspace[0][1]
    for field, value, words in (("x", high + 0.5, "field /pose/x: outside the cell's workspace"),
                                ("y", "", "field /pose/y")):   # an empty field: NaN, sent null
        _fill_pose(page, target | {field: value})
        page.click("#goal-pose")
        page.wait_for_function(
            "() => document.querySelector('#message').className.includes('refused')")
        assert words in _message(page)[1], _message(page)
        page.evaluate("() => { document.querySelector('#message').className = 'message'; }")
    time.sleep(1.0)
    assert not [e for e in rig.events[mark:] if e["kind"] == "goal_accepted"]   # nothing sent
    _fill_pose(page, target)
    page.click("#goal-pose")
    page.wait_for_function(
        "() => document.querySelector('#message').className.includes('ok')", timeout=30_000)
    gid = rig.wait_event("goal_accepted", 30, since=mark)["goal"]
    assert gid.startswith("web-pose-") and gid in _message(page)[1]
    rig.wait_event("skill_started", 60, since=mark, goal=gid)   # the kernel pursues it
    result = rig.wait_event("goal_finished", 180, since=mark, goal=gid)
    reached = rig.states[-1]["objects"]["letter"]
    miss = np.linalg.norm(np.subtract(reached[:2], [target["x"], target["y"]]))
    print(f"goal by pose: {result['skills']} reached {result['reached']}, {100 * miss:.1f} cm "
          "from the target in x, y")
    assert result["reached"], result
    assert not page.errors, page.errors


def test_stop_from_the_page_holds_the_arm(rig, page):
    mark = len(rig.events)
    page.fill("#problem", str(SECOND))
    page.click("#goal")
    started = rig.wait_event("skill_started", 120, since=mark)
    time.sleep(1.0)  # the arm is moving
    page.click("#stop")
    held = rig.wait_event("driver_held", 10, since=mark)
    result = rig.wait_event("goal_finished", 30, since=mark, goal=started["goal"])
    arrived, at = held["details"]["arrived_at_seq"], held["details"]["at_seq"]
    assert at - arrived <= 1, held  # held from the cycle after the stop arrived
    assert not result["reached"] and "stopped" in result["reason"]
    assert rig.wait_event("stopped", 5, since=mark)["operator"] == rig.client.operator
    rig.wait_until(lambda: rig.states and rig.states[-1]["seq"] >= at + 400, 10)
    at_rest = [m for m in list(rig.states) if m["seq"] >= at + 300]   # a copy: it grows
    assert (
        at_rest and np.abs(np.subtract(at_rest[-1]["joints"], at_rest[0]["joints"])).max() < 1e-3
    )
    page.wait_for_function(
        "() => document.querySelector('#status').dataset.kernel === 'stopped'", timeout=10_000
    )
    page.click("#resume")
    rig.wait_event("driver_released", 10, since=mark)
    rig.wait_until(lambda: rig.client.status()["kernel"] == "idle", 10)
    assert not page.errors, page.errors
