"""The operator's live view (labctl.live): its JSON API and access rules on ticks of a real
simulated run, and the page itself in a real browser (Debian's chromium driven by Playwright)
against ``labctl sim --live``: frames and plots drawn, pause holding alpha, stop ending the
run ``aborted`` with the projector dark."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from labctl.cli._experiment import build_pipeline
from labctl.config import Section
from labctl.live.buffer import LiveBuffer, RunInfo
from labctl.live.server import LiveServer, build_app, parse_address
from labctl.loop import Loop, OperatorCommands, Rig
from labctl.protocol import parse_protocol
from labctl.errors import UsageError
from sim.devices import SimRig
from sim.scene import default_scene

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARTIFACTS = Path(os.environ.get("LABCTL_TEST_ARTIFACTS", Path(__file__).resolve().parent.parent / "test-artifacts"))


@pytest.fixture(scope="module")
def fed_buffer():
    """A LiveBuffer fed the ticks of a 3 s simulated ramp (a viewer 'connected' throughout)."""
    proto = parse_protocol(Section({"protocol": "live-api", "profiles": [{"name": "rect", "width": 0.7}],
                                    "program": [{"ramp_to": 1.0, "duration": 3.0}]}, "live.yaml"))
    sim_rig = SimRig(default_scene())
    pipe = build_pipeline(proto, sim_rig.calibration, sim_rig.scene.geometry, sim_rig.projector.size_px,
                          ambient_c=sim_rig.scene.heat.ambient_c)
    commands = OperatorCommands()
    buf = LiveBuffer(RunInfo(proto.name, proto.duration_s, pipe.stations, pipe.allowed, {"rect (theory)": 2.357}),
                     commands, sim_rig.calibration)

    class Viewer:  # keeps the buffer copying frames, as a connected page does
        def tick(self, *a):
            buf.touch()

    rig = Rig("sim", sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close)
    result = Loop(rig, pipe, sinks=(Viewer(), buf), commands=commands).run()
    buf.close(result.exit_status)
    return buf


class Reply:
    def __init__(self, status, headers, content):
        self.status_code, self.headers, self.content = status, headers, content
        self.text = content.decode("utf-8", "replace")

    def json(self):
        return json.loads(self.text)


class Client:
    """Requests to a LiveServer on a free loopback port (urllib: no HTTP client dependency)."""

    def __init__(self, source, token=None):
        self.server = LiveServer(source, "127.0.0.1", 0, token=token).start()
        self.base = f"http://127.0.0.1:{self.server.port}"

    def request(self, method, path, headers=None):
        req = urllib.request.Request(self.base + path, method=method, headers=headers or {})
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                return Reply(r.status, {k.lower(): v for k, v in r.headers.items()}, r.read())
        except urllib.error.HTTPError as e:
            return Reply(e.code, {k.lower(): v for k, v in e.headers.items()}, e.read())

    def get(self, path, headers=None):
        return self.request("GET", path, headers)

    def post(self, path):
        return self.request("POST", path)


@pytest.fixture
def client():
    made = []

    def make(source, token=None):
        made.append(Client(source, token))
        return made[-1]
    yield make
    for c in made:
        c.server.stop()


def test_api_serves_status_tick_history_and_frames_as_valid_json(fed_buffer, client):
    c = client(fed_buffer)
    st = c.get("/api/status").json()
    assert st["tick"] == fed_buffer.n_ticks() - 1 and st["finished"] and st["exit_status"] == "completed"
    assert st["state"] == "up" and st["segment_kind"] == "ramp"
    assert abs(st["alpha_per_L"] - min(1.0, st["t_s"] / 3.0)) < 1e-9
    tick = c.get("/api/tick/latest")
    body = json.loads(tick.text)  # strict JSON: NaN would not parse as null
    n = len(fed_buffer.info.stations_s)
    for key in ("temp_c", "temp_valid", "kbar_per_L", "target_kbar_per_L", "lit", "track_xy_px", "thermal_xy_px"):
        assert len(body["stations"][key]) == n, key
    assert "NaN" not in tick.text
    # the stations are drawn on the downscaled frame: inside it
    xy = np.array([p for p in body["stations"]["track_xy_px"] if p[0] is not None])
    assert xy[:, 0].min() >= 0 and xy[:, 0].max() < 1920 / 4 and xy[:, 1].max() < 1080 / 4
    hist = c.get("/api/history?since=0").json()
    assert len(hist["rows"]) == fed_buffer.n_ticks() and len(hist["rows"][0]) == 4
    assert c.get(f"/api/history?since={fed_buffer.n_ticks() - 2}").json()["rows"].__len__() == 2
    for which, shape in (("visible", (270, 480)), ("thermal", (120, 160))):
        png = c.get(f"/api/frame/{which}.png")
        assert png.status_code == 200 and png.headers["content-type"] == "image/png"
        import cv2
        img = cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_UNCHANGED)
        assert img.shape[:2] == shape
    assert c.get("/").status_code == 200 and "labctl live view" in c.get("/").text
    assert c.get("/api/info").json()["thresholds"] == {"rect (theory)": 2.357}


def view_parts(body: bytes) -> list[bytes]:
    """/api/view's body split into its parts (each a little-endian uint32 length, then it)."""
    out, at = [], 0
    while at < len(body):
        n = int.from_bytes(body[at:at + 4], "little")
        out.append(body[at + 4:at + 4 + n])
        at += 4 + n
    assert at == len(body)
    return out


def test_the_pages_one_request_a_tick_carries_status_arrays_and_both_frames(fed_buffer, client):
    import cv2

    c = client(fed_buffer)
    last = fed_buffer.n_ticks() - 1
    r = c.get(f"/api/view?after=-1&since={last - 1}")
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    status, tick, visible, thermal = view_parts(r.content)
    st = json.loads(status)
    assert st["tick"] == last and st["finished"] and len(st["history"]["rows"]) == 2
    assert json.loads(tick) == c.get("/api/tick/latest").json()  # the same arrays as the API's
    for jpeg, shape in ((visible, (270, 480)), (thermal, (120, 160))):
        assert jpeg[:2] == b"\xff\xd8"  # JPEG
        assert cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_UNCHANGED).shape[:2] == shape
    # the thermal JPEG is the colour map the PNG shows (JPEG's loss: a few levels)
    png = cv2.imdecode(np.frombuffer(c.get("/api/frame/thermal.png").content, np.uint8), cv2.IMREAD_COLOR)
    jpg = cv2.imdecode(np.frombuffer(thermal, np.uint8), cv2.IMREAD_COLOR)
    assert np.median(np.abs(png.astype(int) - jpg.astype(int))) <= 8
    # the tick already drawn: the status alone (the run has ended, so no wait)
    again = view_parts(c.get(f"/api/view?after={last}&since={last + 1}").content)
    assert len(again) == 1 and json.loads(again[0])["history"]["rows"] == []
    assert c.get("/api/view?after=x").status_code == 400
    assert c.get("/api/view?tick=-1").status_code == 400
    # a page that names itself is counted: viewing, and the ticks it was sent (drawn)
    assert c.get("/api/status").json()["pages"] == {"viewing": 0, "ticks_sent": 0}
    for after in (-1, last, -1):
        st = json.loads(view_parts(c.get(f"/api/view?after={after}&since={last + 1}&page=p1").content)[0])
    assert st["pages"] == {"viewing": 1, "ticks_sent": 2} == c.get("/api/status").json()["pages"]
    assert c.get("/api/view?page=a/b").status_code == 400 and c.get("/api/view?page=" + "a" * 33).status_code == 400


def test_bad_requests_get_a_clear_4xx(fed_buffer, client):
    c = client(fed_buffer)
    assert c.get("/api/tick/abc").status_code == 400
    assert c.get("/api/tick/-3").status_code == 400
    assert c.get("/api/history?since=x").status_code == 400
    assert c.get("/api/frame/infrared.png").status_code == 404
    r = c.post("/api/control/light")
    assert r.status_code == 404 and "unknown control" in r.json()["error"]
    assert c.get("/api/control/stop").status_code == 405
    # the run has ended: controls are refused, nothing reaches the loop's command path
    r = c.post("/api/control/stop")
    assert r.status_code == 409 and fed_buffer.commands.take() == []


def test_controls_reach_the_loops_command_path_while_running(client):
    commands = OperatorCommands()
    buf = LiveBuffer(RunInfo("p", 10.0, np.zeros(3), np.ones(3, bool)), commands)
    c = client(buf)
    assert c.post("/api/control/pause").status_code == 202
    assert c.post("/api/control/resume").status_code == 202
    assert c.post("/api/control/stop").status_code == 202
    assert [name for name, _ in commands.take()] == ["pause", "resume", "stop"]
    assert c.get("/api/tick/latest").status_code == 404  # no tick yet: said, not a traceback


def test_a_token_is_required_on_a_non_loopback_bind(client):
    buf = LiveBuffer(RunInfo("p", 10.0, np.zeros(3), np.ones(3, bool)), OperatorCommands())
    c = client(buf, token="s3cret")
    assert c.get("/api/status").status_code == 403
    assert c.get("/").status_code == 403
    assert c.post("/api/control/stop").status_code == 403 and buf.commands.take() == []
    assert c.get("/api/status?token=wrong").status_code == 403
    assert c.get("/api/status?token=s3cret").status_code == 200
    assert c.get("/api/status", headers={"X-Labctl-Token": "s3cret"}).status_code == 200
    # a real server on all interfaces (not loopback): a token is made and enforced
    server = LiveServer(buf, "0.0.0.0", 0).start()
    try:
        assert server.token and f"token={server.token}" in server.url
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(f"http://127.0.0.1:{server.port}/api/status", timeout=10)
        assert err.value.code == 403
        ok = urllib.request.urlopen(f"http://127.0.0.1:{server.port}/api/status?token={server.token}", timeout=10)
        assert ok.status == 200
    finally:
        server.stop()
    loopback = LiveServer(buf, "127.0.0.1", 0)
    assert loopback.token is None


def test_addresses_parse_or_say_what_is_wrong():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:80") == ("0.0.0.0", 80)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("http", "host:port", "1:70000"):
        with pytest.raises(UsageError, match="expected \\[HOST:\\]PORT"):
            parse_address(bad)


# -- the page, in a real browser -------------------------------------------------------------

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def get_json(url):
    with urllib.request.urlopen(url, timeout=10) as r:
        return json.loads(r.read())


@pytest.fixture
def chromium():
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed: .ci/run installs Debian's chromium for this test")
        pytest.skip("needs Debian's chromium (apt-get install chromium), as .ci/run installs")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=[
            "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
            "--disable-component-update", "--disable-sync"])
        try:
            yield browser
        finally:
            browser.close()


def _live_sim(tmp_path, name: str, program: str):
    """A paced ``labctl sim --live`` of a top-hat protocol (``program``: its YAML programme
    lines) on a free port, once its view is up: (process, port, summary path)."""
    proto = tmp_path / f"{name}.yaml"
    proto.write_text(f"protocol: {name}\nprofiles: [{{name: rect, width: 0.7}}]\nprogram:\n{program}")
    port = free_port()
    summary = tmp_path / "summary.json"
    proc = subprocess.Popen([sys.executable, "-m", "labctl", "sim", str(proto), "--realtime", "--quiet",
                             "--live", f"127.0.0.1:{port}", "--summary-json", str(summary)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = time.monotonic()
    while "live view:" not in (line := proc.stdout.readline()):  # the rig is built before the view starts
        if not line and proc.poll() is not None:
            raise AssertionError("labctl sim ended before the live view started")
        if time.monotonic() - t0 > 600:
            proc.kill()
            raise AssertionError("no live view within 600 s")
    return proc, port, summary


def test_the_page_in_a_browser_draws_pauses_and_stops_the_run(chromium, tmp_path):
    proc, port, summary = _live_sim(tmp_path, "live-browser", "  - {ramp_to: 2.0, duration: 120}\n  - {hold: 120}\n")
    base = f"http://127.0.0.1:{port}"
    try:
        page = chromium.new_page(viewport={"width": 1500, "height": 1000})
        page.goto(base + "/")
        # the frame image and the plots have drawn, and the tick counter advances
        page.wait_for_function("Number(document.body.dataset.images || 0) >= 2", timeout=60_000)
        first = int(page.evaluate("document.body.dataset.drawnTick"))
        page.wait_for_function(f"Number(document.body.dataset.drawnTick) > {first + 3}", timeout=60_000)
        for canvas in ("visible", "thermal", "temp", "kbar", "loop"):
            inked = page.evaluate(f"""() => {{
                const c = document.getElementById('{canvas}');
                const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++;
                return n / (d.length / 4); }}""")
            assert inked > 0.02, f"canvas {canvas} is blank"
        assert "centre height" in page.inner_text("#status")
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "live_view.png"), full_page=True)

        # pause: alpha stops changing (the programme ramps 1/60 per s otherwise)
        page.click("#pause")
        time.sleep(1.0)
        a1 = get_json(base + "/api/status")["alpha_per_L"]
        time.sleep(1.5)
        st = get_json(base + "/api/status")
        assert st["paused"] and st["alpha_per_L"] == a1
        page.click("#resume")
        time.sleep(1.5)
        assert get_json(base + "/api/status")["alpha_per_L"] > a1
        # stop: the run ends aborted, the projector dark
        page.click("#stop")
        assert proc.wait(timeout=60) == 3  # aborted (docs/exit-codes.md)
        page.wait_for_function("document.getElementById('control-reply').textContent.includes('run ended')",
                               timeout=30_000)
        assert "run ended: aborted" in page.inner_text("#control-reply")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    result = json.loads(summary.read_text())
    assert result["exit_status"] == "aborted" and "operator" in result["message"]
    assert result["world"]["projector_dark_at_end"] is True


def test_view_of_a_recorded_session_serves_any_tick_and_refuses_controls(tmp_path, client):
    from labctl.cli import main
    from labctl.live.session_source import SessionSource

    proto = tmp_path / "short.yaml"
    proto.write_text("protocol: short\nprofiles: [{name: rect, width: 0.7}]\n"
                     "program:\n  - {ramp_to: 1.0, duration: 3}\n")
    session = tmp_path / "s.h5"
    assert main(["sim", str(proto), "--quiet", "--out", str(session)]) == 0
    source = SessionSource(session, {"rect": 2.357})
    try:
        c = client(source)
        st = c.get("/api/status").json()
        assert st["mode"] == "recorded" and st["finished"] and st["exit_status"] == "completed"
        n = st["n_ticks"]
        assert n > 20 and st["tick"] == n - 1
        t5 = c.get("/api/tick/5").json()
        assert t5["tick"] == 5 and abs(t5["t_s"] - 5 * 0.111) < 1e-6 and abs(t5["alpha_per_L"] - t5["t_s"] / 3) < 1e-9
        assert t5["frames"]["visible"] and c.get("/api/frame/visible.png?tick=5").status_code == 200
        assert c.get(f"/api/tick/{n + 100}").json()["tick"] == n - 1  # past the end: the last one
        assert len(c.get("/api/history").json()["rows"]) == n
        assert c.get("/api/info").json()["mode"] == "recorded"
        assert c.post("/api/control/pause").status_code == 409
    finally:
        source.close()


def test_the_server_process_copies_a_view_only_when_asked_and_serves_the_loops_ticks(client):
    """labctl sim/run --live: the loop's ticks reach the server process through shared
    memory; no view is copied before a page asks, and what is served is the loop's tick."""
    from multiprocessing import shared_memory

    import cv2
    import threading

    from labctl.live import process as lp

    proto = parse_protocol(Section({"protocol": "live-shm", "profiles": [{"name": "rect", "width": 0.7}],
                                    "program": [{"ramp_to": 1.0, "duration": 4.0}]}, "live.yaml"))
    sim_rig = SimRig(default_scene())
    pipe = build_pipeline(proto, sim_rig.calibration, sim_rig.scene.geometry, sim_rig.projector.size_px,
                          ambient_c=sim_rig.scene.heat.ambient_c)
    commands = OperatorCommands()
    port = free_port()
    live = lp.LiveProcess(RunInfo(proto.name, proto.duration_s, pipe.stations, pipe.allowed), commands,
                          sim_rig.calibration, "127.0.0.1", port).start()
    base = f"http://127.0.0.1:{port}"
    names = [live._shared.name]
    polling = threading.Event()
    done = threading.Event()

    def poll():
        polling.wait()
        while not done.is_set():
            get_json(base + "/api/status")

    poller = threading.Thread(target=poll, daemon=True)
    poller.start()

    class Record:  # what the loop had each tick; from tick 12 on a page polls
        ticks: dict = {}
        views_before_asked = None

        def tick(self, k, out, timing, vis, th):
            self.ticks[k] = (out.t_s, out.alpha_per_L, np.array(out.kbar_per_L), np.array(out.lit),
                             np.array(out.track.xy_px), vis.image[::4, ::4].copy(), np.array(th.temp_c))
            if k == 11:
                self.views_before_asked = int(live._header[lp._SEQ])
                polling.set()

    rec = Record()
    rig = Rig("sim", sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close)
    result = None
    try:
        result = Loop(rig, pipe, sinks=(live, rec), commands=commands).run()
        done.set()
        poller.join(10)
        assert rec.views_before_asked == 0  # nobody asked: the loop copied no view
        written = int(live._header[lp._SEQ])
        assert 0 < written <= result.ticks - 12
        st = get_json(base + "/api/status")
        k = st["tick"]
        t_s, alpha, kbar, lit, xy, vis, th = rec.ticks[k]
        assert st["t_s"] == pytest.approx(t_s, abs=1e-9) and st["alpha_per_L"] == pytest.approx(alpha, abs=1e-9)
        body = get_json(f"{base}/api/tick/{k}")
        got = np.array([np.nan if v is None else v for v in body["stations"]["kbar_per_L"]])
        np.testing.assert_allclose(got, np.where(np.isfinite(kbar), kbar, np.nan), atol=1e-5)
        assert body["stations"]["lit"] == lit.tolist()
        with urllib.request.urlopen(f"{base}/api/frame/visible.png?tick={k}", timeout=10) as r:
            png = cv2.imdecode(np.frombuffer(r.read(), np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(png, vis)  # the loop's frame at 1/4, exactly
        hist = get_json(base + "/api/history?since=0")["rows"]
        assert len(hist) == result.ticks and hist[k][0] == pytest.approx(t_s, abs=1e-6)
        names.append(live._layout.name)
    finally:
        done.set()
        polling.set()
        live.close(result.exit_status if result is not None else "failed")
    assert not live.alive
    for name in names:  # the shared memory is gone with the run
        with pytest.raises(FileNotFoundError):
            shared_memory.SharedMemory(name=name)


def test_the_page_says_how_the_run_ended_and_stops_asking(chromium, tmp_path):
    """A run that ends while the page is open: the page draws its last tick, says it ended
    and how (here completed), and makes no request after that (no 'Failed to fetch')."""
    proc, port, summary = _live_sim(tmp_path, "live-end", "  - {ramp_to: 1.0, duration: 8}\n")
    try:
        page = chromium.new_page()
        requests = []
        page.on("request", lambda r: requests.append(r.url))
        page.goto(f"http://127.0.0.1:{port}/")
        assert proc.wait(timeout=120) == 0
        page.wait_for_function("document.getElementById('control-reply').textContent.includes('run ended')",
                               timeout=30_000)
        reply = page.inner_text("#control-reply")
        assert "run ended: completed" in reply and "Failed" not in reply
        assert "ended, completed" in page.inner_text("#status")
        views = sum("/api/view" in u for u in requests)
        time.sleep(2.5)  # the server has gone by now: a page still asking would say so
        assert sum("/api/view" in u for u in requests) == views
        assert page.inner_text("#control-reply") == reply
        assert all(page.eval_on_selector(f"#{b}", "b => b.disabled") for b in ("pause", "resume", "stop"))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert json.loads(summary.read_text())["exit_status"] == "completed"
