"""Screenshot a replay in rerun's web viewer, rendered by headless Chromium (software GL), for a check by eye.

    pip install websocket-client            # and a Chromium: apt-get install chromium
    python scripts/replay_screenshot.py episode.rrd --out replay.png [--wait 10] [--size 1600 1000] [--colors 128]

Serves the recording on 127.0.0.1 (gennbv_warp.replay.serve), starts Chromium headless with SwiftShader and a
DevTools port, opens the viewer's page over the DevTools protocol, waits until the loading screen has gone and then
until two screenshots in a row are the same (the viewer has loaded the recording and drawn it), and writes the last
(Page.captureScreenshot). ``chromium --screenshot`` alone
captures the loading logo: the viewer is WebAssembly that starts after the page's load event.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
                  "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(url: str, timeout: float) -> bytes:
    """GET ``url`` until it answers, for at most ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                return r.read()
        except OSError:
            if time.monotonic() > end:
                raise RuntimeError(f"replay_screenshot: nothing answered at {url} within {timeout:.0f} s") from None
            time.sleep(0.5)


class DevTools:
    """A minimal DevTools-protocol client over one page's websocket."""

    def __init__(self, ws_url: str):
        import websocket  # websocket-client

        self.ws = websocket.create_connection(ws_url, timeout=180, suppress_origin=True)
        self.next_id = 0

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"replay_screenshot: {method} failed: {msg['error']}")
                return msg.get("result", {})

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])


def wait_for_viewer(page: DevTools, timeout: float) -> None:
    """Until the page's loading screen has gone: the viewer's WebAssembly has started and draws on its canvas."""
    gone = ("(() => { const s = document.getElementById('loading_screen');"
            " return !!document.querySelector('canvas') && (!s || s.classList.contains('hidden')"
            " || getComputedStyle(s).display === 'none'); })()")
    end = time.monotonic() + timeout
    while not page.call("Runtime.evaluate", expression=gone, returnByValue=True)["result"].get("value"):
        if time.monotonic() > end:
            raise RuntimeError(f"replay_screenshot: the viewer did not start within {timeout:.0f} s")
        time.sleep(1.0)


def settle(page: DevTools, min_wait: float, max_wait: float, every: float = 3.0) -> bytes:
    """Screenshots every ``every`` s after ``min_wait`` s until two in a row are identical (or ``max_wait``)."""
    time.sleep(min_wait)
    start, last = time.monotonic(), None
    while True:
        png = page.screenshot()
        print(f"screenshot at {time.monotonic() - start:.0f} s", file=sys.stderr)
        digest = hashlib.sha1(png).hexdigest()
        if digest == last or time.monotonic() - start > max_wait:
            return png
        last = digest
        time.sleep(every)


def write_png(png: bytes, path: str, colors: int) -> None:
    if colors:
        from PIL import Image

        Image.open(io.BytesIO(png)).convert("RGB").quantize(colors=colors).save(path, optimize=True)
    else:
        with open(path, "wb") as f:
            f.write(png)


def main(argv=None) -> int:
    from gennbv_warp.replay.serve import serve_command, viewer_url

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("rrd", help="the recording (.rrd)")
    p.add_argument("--out", default="replay.png", help="the screenshot (PNG)")
    p.add_argument("--size", type=int, nargs=2, default=[1600, 1000], metavar=("W", "H"))
    p.add_argument("--wait", type=float, default=10.0, help="seconds after the viewer has started before the first "
                   "screenshot (it streams the recording in, then draws)")
    p.add_argument("--max_wait", type=float, default=120.0, help="seconds more, at most, for the page to settle")
    p.add_argument("--chromium", default="chromium")
    p.add_argument("--colors", type=int, default=0, help="quantize the PNG to this many colours (Pillow), e.g. 128 "
                   "for a small file in the docs")
    args = p.parse_args(argv)
    if not os.path.isfile(args.rrd):
        sys.exit(f"replay_screenshot: no recording at {args.rrd}")

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # so that `finally` ends the server and the browser
    web, grpc, devtools = free_port(), free_port(), free_port()
    # each in its own process group, ended as a group: both start children (rerun's binary, Chromium's renderers)
    profile = tempfile.mkdtemp(prefix="replay_chromium_")
    procs = [subprocess.Popen(serve_command(args.rrd, web, grpc), stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)]
    try:
        wait_for(f"http://127.0.0.1:{web}/", 60)
        procs.append(subprocess.Popen(
            [args.chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--remote-debugging-port={devtools}",
             f"--window-size={args.size[0]},{args.size[1]}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        targets = json.loads(wait_for(f"http://127.0.0.1:{devtools}/json", 60))
        page = DevTools(next(t for t in targets if t["type"] == "page")["webSocketDebuggerUrl"])
        page.call("Emulation.setDeviceMetricsOverride", width=args.size[0], height=args.size[1],
                  deviceScaleFactor=1, mobile=False)
        page.call("Page.enable")
        page.call("Page.navigate", url=viewer_url(web, grpc))
        wait_for_viewer(page, args.max_wait)
        write_png(settle(page, args.wait, args.max_wait), args.out, args.colors)
        print(f"wrote {args.out} ({os.path.getsize(args.out) // 1024} KB)")
    finally:
        for proc in reversed(procs):
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=30)
        shutil.rmtree(profile, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
