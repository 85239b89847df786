"""The web page of a secured cell (mutual TLS and access control on the bus) whose config says
``web: {watch_token: true}``, in a real headless Chromium: kernel, driver and ``skillcell web`` as
processes, each on its certificate, zenoh over TLS on loopback, PyBullet DIRECT. Without the
token the page's scene, stream and meshes are refused (403) and the page asks for it; a wrong one
is refused again; with it the page shows the cell's state, come over TLS."""

from __future__ import annotations

import http.client
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from loopback import end, free_port, wait_for
from test_web import CHROMIUM, CHROMIUM_ARGS

from skillcell.bus.certs import write_certs
from skillcell.config import load_cell

ROOT = Path(__file__).resolve().parents[1]
SECURED = ROOT / "cells" / "secured" / "scrabble-task1.yaml"
TOKEN = "watch-token-3f9a"
OPERATOR = "alice"
START_S = 60.0
pytestmark = [pytest.mark.slow, pytest.mark.realtime,
              pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"no {CHROMIUM}")]


def _get(port: int, path: str, **headers: str) -> tuple[int, dict[str, str], bytes]:
    """``(status, headers, body)`` of a GET; a stream's first event only."""
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        connection.request("GET", path, headers={k.replace("_", "-"): v
                                                 for k, v in headers.items()})
        answer = connection.getresponse()
        stream = answer.getheader("Content-Type") == "text/event-stream"
        body = answer.readline() if stream else answer.read()
        return answer.status, dict(answer.getheaders()), body
    finally:
        connection.close()


@pytest.fixture(scope="module")
def cell_web(tmp_path_factory, task1_gtn_file):
    """The secured cell's processes and its page's port."""
    tmp = tmp_path_factory.mktemp("web-watch")
    raw = yaml.safe_load(SECURED.read_text())
    raw["bus"].update(listen=[f"tls/127.0.0.1:{free_port()}"], operators=[OPERATOR])
    raw["bus"]["tls"]["certs"] = str(tmp / "certs")
    raw["web"] = {"watch_token": True}
    path = tmp / "secured.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    cell = load_cell(path)
    write_certs(tmp / "certs", cell.name, [*cell.bus.tls.identities.values(), OPERATOR])
    port = free_port()
    env = {**os.environ, "SKILLCELL_WEB_TOKEN": TOKEN}
    procs = []
    for role, *args in (("kernel", "--gtn", str(task1_gtn_file)), ("driver",),
                        ("web", "--gtn", str(task1_gtn_file), "--port", str(port))):
        with open(tmp / f"{role}.out", "w") as out:
            procs.append(subprocess.Popen([sys.executable, "-m", "skillcell", role, str(path),
                                           *args], stdout=out, stderr=subprocess.STDOUT,
                                          env=env))
    try:
        wait_for(lambda: "watching needs the token" in (tmp / "web.out").read_text(), START_S,
                 "the page server", poll=0.2)
        yield cell, port
    finally:
        for p in reversed(procs):
            end(p)


def test_without_the_token_the_pages_data_is_refused(cell_web):
    _, port = cell_web
    assert _get(port, "/")[0] == 200   # the page's code, that asks for the token
    for path in ("/api/scene", "/api/stream", "/robot/meshes/collision/link1.obj", "/other"):
        status, _, body = _get(port, path)
        assert status == 403 and "needs its token" in json.loads(body)["error"], path
        status, _, body = _get(port, path, X_Skillcell_Token="not-it")
        assert status == 403 and "not the cell's" in json.loads(body)["error"], path
    for cookie in ("skillcell-watch=forged", "skillcell-watch", '=";;\\x00'):
        assert _get(port, "/api/stream", Cookie=cookie)[0] == 403, cookie
    status, headers, _ = _get(port, "/api/scene", X_Skillcell_Token=TOKEN)
    assert status == 200 and TOKEN not in headers["Set-Cookie"]
    assert "HttpOnly" in headers["Set-Cookie"] and "SameSite=Strict" in headers["Set-Cookie"]
    cookie = headers["Set-Cookie"].split(";")[0]
    status, _, first = _get(port, "/api/stream", Cookie=cookie)
    assert status == 200 and json.loads(first.removeprefix(b"data: "))["type"] == "snapshot"
    assert _get(port, "/robot/meshes/collision/link1.obj", Cookie=cookie)[0] == 200


def test_the_page_asks_for_the_token_then_shows_the_secured_cells_state(cell_web):
    from playwright.sync_api import sync_playwright

    cell, port = cell_web
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            tab = browser.new_page(viewport={"width": 1400, "height": 900})
            errors: list[str] = []
            tab.on("pageerror", lambda e: errors.append(str(e)))
            tab.goto(f"http://127.0.0.1:{port}/")
            tab.wait_for_selector("#watch:not([hidden])", timeout=20_000)
            assert "needs its token" in tab.locator("#watch-why").inner_text()
            assert not tab.evaluate("() => skillcell.ready")
            tab.fill("#watch-token", "not-it")
            tab.click("#watch-go")
            tab.wait_for_function("() => skillcell.refusals.length === 2")
            assert "not the cell's" in tab.locator("#watch-why").inner_text()
            tab.fill("#watch-token", TOKEN)
            tab.click("#watch-go")
            tab.wait_for_function("() => skillcell.ready && skillcell.lastState !== null",
                                  timeout=30_000)
            assert tab.locator("#watch").is_hidden()
            assert tab.locator("#token").input_value() == TOKEN   # for the controls too
            tab.wait_for_function("() => document.querySelector('#status').dataset.kernel "
                                  "=== 'idle'", timeout=20_000)
            tab.wait_for_function(
                "() => skillcell.arm.every((link) => link.children.length > 0)", timeout=20_000)
            seq = tab.evaluate("() => skillcell.lastState.seq")
            tab.wait_for_timeout(4000)   # live: the driver's states, come over TLS
            assert tab.evaluate("() => skillcell.lastState.seq") > seq + 1000
            print(f"state on the page at {tab.evaluate('() => skillcell.stateRate')} Hz")
            for name in cell.objects:
                text = tab.locator(f'#objects li[data-object="{name}"]').inner_text()
                assert text.startswith(f"{name}: ") and text.endswith(" m"), text
            assert "driver alive" in tab.locator("#status").inner_text()
            assert not errors, errors
        finally:
            browser.close()
