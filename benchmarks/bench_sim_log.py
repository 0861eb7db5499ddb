"""The simulated vehicle's logger and log protocol: what logging costs per vehicle-second
(SDLOG_PROFILE 1 and 25, frames run without the wire), and how fast a real MAVSDK client
downloads a flight's log over UDP loopback.

    PYTHONPATH=. python benchmarks/bench_sim_log.py [--hover 20] [--speed 4] [--budget 65536]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def logger_cost(seconds: float) -> None:
    from test_sim_log import _fly, _vehicle

    for profile in (1, 25):
        with tempfile.TemporaryDirectory() as d:
            v = _vehicle(Path(d), {"SDLOG_PROFILE": profile})
            try:
                _fly(v, 1.0, land_at=())  # warm up (the arming frame)
                c0, cpu0 = time.process_time(), v.logger.cpu_s
                _fly(v, 1.0 + seconds, land_at=())
                total = time.process_time() - c0
                cpu = v.logger.cpu_s - cpu0
                size = v.logger.path.stat().st_size if v.logger.path else 0
            finally:
                v.close()
        print(f"SDLOG_PROFILE {profile:2d}: logger {1e3 * cpu / seconds:5.1f} ms CPU per "
              f"vehicle-second, the vehicle with it {1e3 * total / seconds:5.1f} ms; "
              f"{size / (seconds + 0.5) / 1e3:5.0f} kB per vehicle-second")


async def _download(v, hover_s: float) -> tuple[int, float]:
    from rcac_companion.flight import log_download as ld
    from rcac_companion.flight.connection import connect, parse_connection_url, wait_healthy
    from sim_helpers import api_url

    ap = await connect(parse_connection_url(api_url(v)), 20.0)
    try:
        await wait_healthy(ap, 30.0)
        await ld.set_identification_logging(ap)
        await ld.reboot(ap, 20.0)
        await ap.action.arm()
        await ap.action.takeoff()
        await asyncio.sleep(hover_s / v.speed_factor)
        await ap.action.land()
        async for armed in ap.telemetry.subscribe_armed():
            if not armed:
                break
        with tempfile.TemporaryDirectory() as d:
            t0 = time.monotonic()
            path = await ld.download_log(ap, Path(d), show_progress=False)
            dt = time.monotonic() - t0
            return path.stat().st_size, dt
    finally:
        ap.close()


def download_speed(hover_s: float, speed: float, budget: int) -> None:
    from sim_helpers import running_vehicle

    with running_vehicle(speed_factor=speed, boot_s=0.5) as v:
        requests = []
        for server in v.log_servers.values():
            server.bytes_per_frame = budget
            handle = server.handle

            def counting(msg, handle=handle):
                if msg.get_type() == "LOG_REQUEST_DATA":
                    requests.append(msg.count)
                handle(msg)

            server.handle = counting
        size, dt = asyncio.run(_download(v, hover_s))
    chunk = max(set(requests), key=requests.count) if requests else 0
    others = sum(1 for c in requests if c != chunk)
    print(f"download: {size / 1e6:.2f} MB in {dt:.2f} s = {size / dt / 1e6:.2f} MB/s over UDP "
          f"loopback (speed factor {speed:g}, {budget} bytes per frame); {len(requests)} "
          f"LOG_REQUEST_DATA of {chunk} bytes (MAVSDK's chunk) and {others} others (missing "
          "bins, the last chunk)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hover", type=float, default=20.0, help="vehicle seconds in the air")
    ap.add_argument("--speed", type=float, default=4.0, help="the vehicle's speed factor")
    ap.add_argument("--budget", type=int, default=65536, help="log bytes per frame")
    ap.add_argument("--cost-seconds", type=float, default=30.0)
    args = ap.parse_args(argv)
    logger_cost(args.cost_seconds)
    download_speed(args.hover, args.speed, args.budget)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
