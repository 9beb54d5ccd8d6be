"""The situation display with 100 boats: the page's frame time, and the service's loop lag with and
without the display.

Three cases side by side in one run, each 100 simulated boats (``mpc-track sitl``, a process of its
own) streaming GLOBAL_POSITION_INT at 10 Hz at 1× in a sunflower formation, as in
``benchmarks/service.py``:

* **service**: the tracking service alone;
* **+ display**: with its HTTP/WebSocket server, no page open (the pushes encode nothing);
* **+ page**: with the page open in headless chromium (a child process, so the browser driver does
  not share the service's loop): the service's loop lag, and the page's frame time — the time the
  page spends drawing one frame (map every frame; panel and plots at most 5 times a second),
  read from the page's own ``window.mpcTrack.frameMs``.

Usage::

    python benchmarks/web.py            # 30 s per case
    python benchmarks/web.py --quick    # 15 s per case

Medians and p99 of this machine under its current load; compare cases within one run. Needs
/usr/bin/chromium and playwright (pip) for the third case.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mpc_track.services.service.config import load_service_config
from mpc_track.services.service.mission import MissionSettings, free_udp_port, start_fleet, stop_fleet
from mpc_track.services.service.tracking import ServiceError, TrackingService
from mpc_track.services.web import HttpSettings, run_with_display

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
BOATS = 100


async def measure(case: str, duration_s: float, out: Path) -> dict:
    gcs, tbr = free_udp_port(), free_udp_port()
    settings = MissionSettings(boats=BOATS, duration_s=duration_s, speedup=1.0, target="paper-path", out=str(out))
    fleet = start_fleet(settings, gcs, tbr, out / "truth.jsonl")
    config = load_service_config(None, {"boats": list(range(1, BOATS + 1)), "mavlink": [f"udpin:127.0.0.1:{gcs}"],
                                        "tbr": f"udpin:127.0.0.1:{tbr}", "arm": True, "out": str(out),
                                        "startup_timeout_s": 60.0, "position_rate_hz": 10.0,
                                        "tracker.formation.kind": "sunflower"})
    service = TrackingService(config, status=None)
    page: asyncio.subprocess.Process | None = None
    page_seconds = max(5.0, duration_s - 8.0)

    def announce(line: str) -> None:
        if case == "+ page" and line.startswith("display: "):
            launch.set_result(line.split(" ", 1)[1])

    launch: asyncio.Future = asyncio.get_running_loop().create_future()
    try:
        run = (service.run(duration_s=duration_s) if case == "service" else
               run_with_display(service, asyncio.Event(), duration_s, HttpSettings("127.0.0.1", 0),
                                truth_path=out / "truth.jsonl", announce=announce))
        task = asyncio.ensure_future(run)
        if case == "+ page":
            url = await launch
            while service.run_facts is None and not task.done():  # the browser's start-up after the fleet's
                await asyncio.sleep(0.2)
            page = await asyncio.create_subprocess_exec(sys.executable, __file__, "--page", url, str(page_seconds),
                                                        stdout=asyncio.subprocess.PIPE)
        summary = (await task).as_dict()
        frames = json.loads((await page.communicate())[0]) if page is not None else None
    finally:
        if page is not None and page.returncode is None:
            page.kill()
            await page.wait()
        await asyncio.to_thread(stop_fleet, fleet)
    return {"case": case, "samples": summary["samples"], "loop_lag_ms": summary["loop_lag_ms"], "frames": frames}


def page_frames(url: str, seconds: float) -> dict:
    """Open the page, wait for the fleet, then collect ``seconds`` of frame times (ms)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 850})
        page.goto(url)
        started = time.monotonic()
        page.wait_for_function("() => window.mpcTrack.state.telemetry && window.mpcTrack.state.telemetry.t_s !== null",
                               timeout=90_000)
        page.evaluate("window.mpcTrack.frameMs.length = 0")
        page.wait_for_timeout(1000 * max(1.0, seconds - (time.monotonic() - started)))
        frames = page.evaluate("Array.from(window.mpcTrack.frameMs)")
        boats = page.evaluate("window.mpcTrack.state.telemetry.boats.length")
        browser.close()
    return {"frame_ms": frames, "boats": boats}


def stats(values) -> str:
    if not values:
        return f"{'–':>8}/{'–':<8}"
    a = np.asarray(values, float)
    return f"{np.median(a):8.2f}/{np.percentile(a, 99):<8.2f}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="15 s per case")
    parser.add_argument("--page", nargs=2, metavar=("URL", "SECONDS"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.page:
        print(json.dumps(page_frames(args.page[0], float(args.page[1]))))
        return 0
    duration_s = 15.0 if args.quick else 30.0
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, case in enumerate(("service", "+ display", "+ page")):
            for attempt in range(3):  # a loaded machine may fail the fleet's start-up, which is not measured here
                try:
                    results.append(asyncio.run(measure(case, duration_s, Path(tmp, f"{k}-{attempt}"))))
                    break
                except ServiceError as exc:
                    print(f"{case}: start-up failed, again ({str(exc)[:120]}…)", file=sys.stderr)
            else:
                raise SystemExit(f"{case}: the fleet did not start three times")
    base = (results[0]["loop_lag_ms"] or {}).get("median") or float("nan")
    print(f"{BOATS} boats at 1x, 10 Hz positions, {duration_s:g} s per case")
    print(f"{'case':>10} {'samples':>7} {'loop lag med/p99 ms':>19} {'lag ratio':>9} {'frames':>6} "
          f"{'frame med/p99 ms':>17}")
    for r in results:
        lag = r["loop_lag_ms"] or {}
        frames = (r["frames"] or {}).get("frame_ms", [])
        print(f"{r['case']:>10} {r['samples']:7d} "
              f"{lag.get('median', float('nan')):9.2f}/{lag.get('p99', float('nan')):<9.2f} "
              f"{lag.get('median', float('nan')) / base:9.2f} {len(frames):6d} {stats(frames)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
