"""``simify view`` measured: start-up to a served page and to a drawn scene, recording sizes.

Run: ``python benchmarks/viewer.py [--job DIR] [--out FILE] [--compare-viser]``.

A ``simify run`` job of three objects (a rendered capture of a box, a can and a block; a short
search; a simulated execution with pictures) is made in ``--job`` unless it is there already.
Then ``simify view`` is started on each of its folders (the scene, the search and the execution
with ``--scene``, the whole job), and headless Chromium (Debian's ``chromium``, WebGL in
software through SwiftShader) opens the page through the DevTools protocol and takes a
screenshot every quarter second until the 3D view holds the objects' colours and stops
changing. Measured per folder: seconds from the command's start to the page served (HTTP 200),
to the scene drawn (``drawn_s``: the first of two alike screenshots with the objects' colours)
and to the second of them (``settled_s``), the
size of the recording (``--save``), and the screenshot's checks (distinct colours and the
share of saturated pixels in the 3D view: a blank or grey view has almost none).
``--compare-viser`` times the same scene shown with viser (if installed): the measurement
behind the choice of viewer (docs/viewer.md). Everything runs on 127.0.0.1.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import math
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
SIMIFY = [sys.executable, "-m", "simify.cli"]
WIDTH, HEIGHT = 1280, 800
#: The 3D view's part of the page (fractions of width and height) in the viewer's layout.
VIEWPORT = (0.02, 0.10, 0.58, 0.62)


class WebSocket:
    """The client side of a text WebSocket (RFC 6455), enough for the DevTools protocol."""

    def __init__(self, url: str):
        host, port, path = re.fullmatch(r"ws://(127\.0\.0\.1|localhost):(\d+)(/.*)", url).groups()
        self.sock = socket.create_connection((host, int(port)), timeout=120)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n".encode()
        )
        self.buffer = b""
        while b"\r\n\r\n" not in self.buffer:
            self.buffer += self.sock.recv(4096)
        head, self.buffer = self.buffer.split(b"\r\n\r\n", 1)
        if b" 101 " not in head.split(b"\r\n")[0]:
            raise ConnectionError(head.decode(errors="replace"))

    def send(self, text: str) -> None:
        data, mask = text.encode(), os.urandom(4)
        n = len(data)
        head = bytes([0x81]) + (
            bytes([0x80 | n])
            if n < 126
            else bytes([0x80 | 126]) + struct.pack(">H", n)
            if n < 65536
            else bytes([0x80 | 127]) + struct.pack(">Q", n)
        )
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
        self.sock.sendall(head + mask + masked)

    def _read(self, n: int) -> bytes:
        while len(self.buffer) < n:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise ConnectionError("the browser closed the connection")
            self.buffer += chunk
        out, self.buffer = self.buffer[:n], self.buffer[n:]
        return out

    def recv(self) -> str:
        parts = []
        while True:
            first, second = self._read(2)
            n = second & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            parts.append(self._read(n))
            if first & 0x80:
                return b"".join(parts).decode()


class Browser:
    """Headless Chromium driven through the DevTools protocol on 127.0.0.1."""

    FLAGS = ("--headless=new", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
             "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--enable-webgl",
             "--no-first-run", "--disable-extensions", "--disable-background-networking",
             "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0")  # fmt: skip

    def __init__(self):
        chromium = shutil.which("chromium")
        if chromium is None:
            raise SystemExit(
                "viewer benchmark: no `chromium` on PATH (Debian: apt-get install chromium)"
            )
        self.profile = tempfile.mkdtemp(prefix="viewer-chromium-")
        command = [chromium, *self.FLAGS,
                   f"--window-size={WIDTH},{HEIGHT}", f"--user-data-dir={self.profile}",
                   "about:blank"]  # fmt: skip
        self.proc = subprocess.Popen(command, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                     text=True)  # fmt: skip
        port = None
        for line in self.proc.stderr:
            found = re.search(r"DevTools listening on ws://127\.0\.0\.1:(\d+)/", line)
            if found:
                port = int(found.group(1))
                break
        pages = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list").read())
        self.ws = WebSocket(next(p for p in pages if p["type"] == "page")["webSocketDebuggerUrl"])
        self.counter = 0
        self.call("Emulation.setDeviceMetricsOverride", width=WIDTH, height=HEIGHT,
                  deviceScaleFactor=1, mobile=False)  # fmt: skip

    def call(self, method: str, **params):
        self.counter += 1
        self.ws.send(json.dumps({"id": self.counter, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.recv())
            if message.get("id") == self.counter:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})

    def screenshot(self) -> Image.Image:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        return Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB")

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=20)
        shutil.rmtree(self.profile, ignore_errors=True)


def canvas_checks(image: Image.Image) -> dict:
    """Distinct colours, pixel std and share of saturated pixels in the 3D view's area."""
    w, h = image.size
    x0, y0, x1, y1 = VIEWPORT
    crop = np.asarray(image.crop((int(x0 * w), int(y0 * h), int(x1 * w), int(y1 * h))), float)
    flat = crop.reshape(-1, 3)
    saturation = (flat.max(1) - flat.min(1)) / np.maximum(flat.max(1), 1.0)
    return {
        "distinct_colours": int(len(np.unique(flat.astype(np.uint8), axis=0))),
        "pixel_std": round(float(flat.std()), 1),
        "saturated_share": round(float((saturation > 0.35).mean()), 4),
    }


def drawn(checks: dict) -> bool:
    """Objects' colours in the 3D view (a blank, grey or loading page has none)."""
    return checks["saturated_share"] > 0.0005 and checks["distinct_colours"] > 150


def settled(previous: Image.Image | None, image: Image.Image) -> bool:
    """The page changed little since the last screenshot (loading screens animate)."""
    if previous is None:
        return False
    a, b = np.asarray(previous, float), np.asarray(image, float)
    return float(np.abs(a - b).mean()) < 1.0


def wait_served(url: str, proc: subprocess.Popen, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"simify view exited {proc.returncode}: {proc.stderr.read()}")
        try:
            if urllib.request.urlopen(url, timeout=2).status == 200:
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"{url} not served after {timeout} s")


def measure(browser: Browser, argv: list[str], port: int, shot: Path, timeout: float) -> dict:
    """Start ``argv`` (serving on ``port``), time it to served and drawn, keep a screenshot."""
    browser.call("Page.navigate", url="about:blank")  # the last page stops drawing
    time.sleep(3.0)
    load = round(os.getloadavg()[0], 2)
    start = time.monotonic()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)  # fmt: skip
    try:
        wait_served(f"http://127.0.0.1:{port}/", proc, timeout)
        served = time.monotonic() - start
        line = ""
        while "http://" not in line:
            line = proc.stdout.readline()
        url = re.search(r"(http://127\.0\.0\.1:\S+)", line).group(1)
        browser.call("Page.navigate", url=url)
        checks, image, previous, shot_at, seconds = {}, None, None, [], math.nan
        while time.monotonic() - start < timeout:
            time.sleep(0.25)
            previous, image = image, browser.screenshot()
            checks = canvas_checks(image)
            shot_at.append(time.monotonic() - start)
            if drawn(checks) and settled(previous, image):
                # drawn when the first of the two alike screenshots was taken (a busy page
                # answers a screenshot late: seconds apart while the viewer starts)
                seconds = shot_at[-2]
                break
        settled_s = time.monotonic() - start
        time.sleep(2.0)  # a last frame with everything streamed in
        image = browser.screenshot()
        checks = canvas_checks(image)
        shot.parent.mkdir(parents=True, exist_ok=True)
        image.convert("P", palette=Image.Palette.ADAPTIVE, colors=192).save(shot, optimize=True)
        return {
            "served_s": round(served, 2),
            "drawn_s": round(seconds, 2),
            "settled_s": round(settled_s, 2),
            "load_1min": load,
            "drawn": drawn(checks),
            **checks,
            "screenshot": shot.name,
        }
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()


def make_job(job: Path) -> None:
    """A ``simify run`` job of three objects: capture, scene, search, evaluation, execution."""
    import trimesh

    from real2sim.frames import Intrinsics, look_at
    from real2sim.inputs import write_input
    from real2sim.rgbd_renderer import render
    from simify.pipeline import PipelineConfig, run_pipeline

    table = trimesh.creation.box((1.0, 1.0, 0.04))
    table.apply_translation((0, 0, -0.02))
    box = trimesh.creation.box((0.09, 0.055, 0.07))
    box.apply_translation((-0.12, 0.0, 0.035))
    can = trimesh.creation.cylinder(radius=0.03, height=0.10, sections=48)
    can.apply_translation((0.10, 0.03, 0.05))
    block = trimesh.creation.box((0.05, 0.05, 0.05))
    block.apply_translation((0.0, 0.12, 0.025))
    intrinsics = Intrinsics(fx=300, fy=300, cx=160, cy=120, width=320, height=240)
    pose = look_at((0.05, -0.55, 0.45), (0.0, 0.0, 0.05))
    frame = render([table, box, can, block], intrinsics, pose).frame
    capture = write_input(job.parent / f"{job.name}-capture", [frame])
    config = PipelineConfig(task="stacking", num_envs=16, generations=4,
                            validation_candidates=4, repeats=32)  # fmt: skip
    run_pipeline(capture, job, config)


def viser_scene(browser: Browser, scene: Path, port: int, shot: Path, timeout: float) -> dict:
    """The scene folder in viser (the alternative): points over meshes, timed the same way."""
    script = (
        "import sys, time, json, trimesh, viser; from pathlib import Path;"
        "from simify.view.scene_reader import read_scene;"
        "s = read_scene(sys.argv[1]);"
        "v = viser.ViserServer(host='127.0.0.1', port=int(sys.argv[2]));"
        "[v.scene.add_mesh_simple(f'/o/{o.name}', o.vertices, o.faces, position=o.pose[:3],"
        " wxyz=o.pose[3:], color=(31, 120, 181), opacity=0.6) for o in s.objects];"
        "[v.scene.add_point_cloud(f'/p/{o.name}', o.points, colors=(214, 38, 41),"
        " point_size=0.003) for o in s.objects if o.points is not None];"
        "c = sum(o.pose[:3] for o in s.objects) / len(s.objects);"
        "v.initial_camera.look_at = c; v.initial_camera.position = c + (0.35, -0.5, 0.4);"
        "print('http://127.0.0.1:' + sys.argv[2] + '/', flush=True); time.sleep(600)"
    )
    argv = [sys.executable, "-c", script, str(scene), str(port)]
    return measure(browser, argv, port, shot, timeout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--job", type=Path, default=None, help="the simify run folder (made if missing)"
    )
    parser.add_argument("--out", type=Path, default=RESULTS / "viewer.json")
    parser.add_argument("--shots", type=Path, default=RESULTS / "viewer")
    parser.add_argument("--port", type=int, default=9190)
    parser.add_argument("--timeout", type=float, default=120.0)
    parser.add_argument("--compare-viser", action="store_true")
    args = parser.parse_args()
    browser = Browser()  # first: without a browser nothing below can be measured
    tmp = Path(tempfile.mkdtemp(prefix="viewer-bench-"))
    job = args.job or tmp / "job"
    if not (job / "pipeline.json").is_file():
        make_job(job)
    cases = {
        "scene": [str(job / "scene")],
        "search": [str(job / "search"), "--scene", str(job / "scene")],
        "execution": [str(job / "execution"), "--scene", str(job / "scene")],
        "pipeline": [str(job)],
    }
    rows = {}
    try:
        for name, target in cases.items():
            rrd = tmp / f"{name}.rrd"
            argv = [*SIMIFY, "view", *target, "--port", str(args.port), "--no-browser",
                    "--save", str(rrd)]  # fmt: skip
            row = measure(browser, argv, args.port, args.shots / f"{name}.png", args.timeout)
            row["recording_mb"] = round(rrd.stat().st_size / 1e6, 3)
            rows[name] = row
            print(name, row, flush=True)
        if args.compare_viser:
            shot = args.shots / "viser_scene.png"
            rows["viser_scene"] = viser_scene(browser, job / "scene", args.port + 7, shot,
                                              args.timeout)  # fmt: skip
    finally:
        browser.close()
    placed = json.loads((job / "execution" / "execution.json").read_text())["objects"]
    print("\n| folder | served (s) | drawn (s) | settled (s) | recording (MB) | colours |"
          " saturated |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, r in rows.items():
        print(f"| {name} | {r['served_s']} | {r['drawn_s']} | {r['settled_s']} |"
              f" {r.get('recording_mb', '–')} | {r['distinct_colours']} |"
              f" {r['saturated_share']} |")  # fmt: skip
    data = {"machine": f"{os.cpu_count()} cores", "browser": "chromium headless, SwiftShader",
            "objects_executed": len(placed), "rows": rows}  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(data, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
