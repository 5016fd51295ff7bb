"""A screenshot of a recording (.rrd) as Rerun's web viewer shows it, taken headless.

Rerun's own viewer renders it: the web viewer (``rerun --web-viewer``) in headless Chromium
(WebGL on its software rasteriser, SwiftShader), the recording served over HTTP beside it,
the page captured through the DevTools protocol after ``--wait`` seconds (loading and
rendering on a software rasteriser is slow: a minute or more on a busy machine).

Needs the ``rerun`` executable of rerun-sdk, ``chromium`` (Debian: ``apt-get install
chromium``) and the ``websockets`` package.

    python benchmarks/rerun_screenshot.py runs/x/replay.rrd shot.png --wait 150
    python benchmarks/rerun_screenshot.py --demo /tmp/spatial-rerun.rrd \
        docs/img/spatial-rerun.png --wait 170

``--demo`` first records the recording itself: the preset ``panda``'s scene, one scripted
episode stepped through ``SpatialArm`` (the tool started 6 cm above the opening's floor,
3 cm and 2 cm off its centre, pushed with ``control.force`` into the plate's normal plus
(-3, -2, 0) N for 2 s), shown as ``forcerl replay`` shows a spatial trace.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import contextlib
import functools
import http.server
import json
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path


def rerun_executable() -> str | None:
    """The viewer binary itself (the ``rerun`` on PATH is a launcher that starts it as a
    child, which would outlive a terminated launcher)."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.is_file():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _CorsHandler(http.server.SimpleHTTPRequestHandler):
    def end_headers(self) -> None:
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, *args: object) -> None:
        pass


async def _capture(ws_url: str, url: str, out: Path, wait: float, width: int,
                   height: int) -> None:
    import websockets

    async with websockets.connect(ws_url, max_size=1 << 28) as ws:
        n = 0

        async def call(method: str, **params: object) -> dict:
            nonlocal n
            n += 1
            await ws.send(json.dumps({"id": n, "method": method, "params": params}))
            while True:
                msg = json.loads(await ws.recv())
                if msg.get("id") == n:
                    return msg

        await call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                   deviceScaleFactor=1, mobile=False)
        await call("Page.navigate", url=url)
        end = time.monotonic() + wait
        while time.monotonic() < end:  # let the page's events flow while it loads
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(ws.recv(), max(0.01, min(1.0, end - time.monotonic())))
        shot = await call("Page.captureScreenshot", format="png")
        out.write_bytes(base64.b64decode(shot["result"]["data"]))


def demo(rrd: Path, steps: int = 40) -> None:
    """The scripted episode of ``--demo`` into ``rrd`` (the module docstring)."""
    import numpy as np
    import rerun as rr

    from forcerl_cli import load_experiment
    from forcerl_cli.sim.spatial import SpatialArm
    from forcerl_cli.viz import rerun_spatial as rs
    from forcerl_cli.viz.watch_spatial import record

    cfg = load_experiment("panda")
    arm = SpatialArm(cfg)
    info = arm.info
    start = info.goal + 0.06 * info.R[:, 2] + np.array([0.03, 0.02, 0.0])
    push = np.array([-cfg.control.force * info.R[:, 2] + [-3.0, -2.0, 0.0]])
    ep = record(arm, lambda obs: push, start, steps, policy="scripted", stop=False)
    stream = rr.RecordingStream("forcerl")
    stream.save(str(rrd), default_blueprint=rs.layout(cfg))
    rs.EpisodeViews(stream, cfg, arm.model, info).show(ep)
    stream.flush()
    stream.disconnect()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("png", type=Path)
    ap.add_argument("--wait", type=float, default=120.0, help="seconds before the capture")
    ap.add_argument("--size", default="1600x1000", help="viewport, WIDTHxHEIGHT")
    ap.add_argument("--demo", action="store_true",
                    help="first record the scripted panda episode into RRD")
    args = ap.parse_args()
    if args.demo:
        demo(args.rrd)
    width, height = (int(v) for v in args.size.split("x"))
    rerun = rerun_executable()
    for name, exe in (("rerun", rerun), ("chromium", shutil.which("chromium"))):
        if exe is None:
            print(f"error: {name} is not installed", file=sys.stderr)
            return 2
    if not args.rrd.is_file():
        print(f"error: {args.rrd}: no such recording", file=sys.stderr)
        return 2
    viewer_port, grpc_port, http_port, cdp_port = (free_port() for _ in range(4))
    handler = functools.partial(_CorsHandler, directory=str(args.rrd.resolve().parent))
    files = http.server.ThreadingHTTPServer(("127.0.0.1", http_port), handler)
    threading.Thread(target=files.serve_forever, daemon=True).start()
    viewer = subprocess.Popen([str(rerun), "--web-viewer", "--web-viewer-port", str(viewer_port),
                               "--port", str(grpc_port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    browser = subprocess.Popen(
        ["chromium", "--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
         f"--window-size={width},{height}", f"--remote-debugging-port={cdp_port}",
         "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        tabs: list = []
        while not tabs:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{cdp_port}/json") as r:
                    tabs = [t for t in json.load(r) if t["type"] == "page"]
            except OSError:
                if time.monotonic() > deadline:
                    print("error: chromium did not start", file=sys.stderr)
                    return 2
                time.sleep(0.2)
        source = urllib.parse.quote(f"http://127.0.0.1:{http_port}/{args.rrd.name}", safe="")
        url = f"http://127.0.0.1:{viewer_port}/?url={source}"
        asyncio.run(_capture(tabs[0]["webSocketDebuggerUrl"], url, args.png, args.wait,
                             width, height))
    finally:
        for proc in (browser, viewer):
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
        files.shutdown()
    print(f"{args.png}: {args.rrd} as Rerun's web viewer shows it after {args.wait:g} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
