"""What the Live page's waveform stream costs per viewer (issue 16): bytes/s of the telemetry WebSocket with the
query the page sends (web/live.js: STREAM_SIGNALS at STREAM_RATE_HZ messages/s, STREAM_SAMPLE_HZ samples/s).

Starts `hmcl serve` (sim driver; benchmarks/api_load.py's `serving`), starts a paced run of
protocols/partial-91.yaml and reads /api/v1/stream as the page does (the token in the subprotocol) until the run
ends; prints messages/s, samples per signal per second, bytes/s of the data messages and the mean message size.

    python3 benchmarks/live_stream_load.py
"""

import asyncio
import json
import re
import secrets
import tempfile
import time

import websockets

from api_load import ROOT, serving

LIVE_JS = ROOT / "web" / "live.js"


def page_query() -> dict:
    """The stream query of web/live.js (its STREAM_* constants)."""
    source = LIVE_JS.read_text()
    signals = json.loads(re.search(r"STREAM_SIGNALS = (\[[^\]]*\])", source).group(1))
    rate, sample = re.search(r"STREAM_RATE_HZ = (\d+), STREAM_SAMPLE_HZ = (\d+)", source).groups()
    return {"signals": ",".join(signals), "rate_hz": rate, "sample_hz": sample}


async def read_stream(url: str, token: str, run_id: str) -> dict:
    """(messages, bytes, samples per signal, s) of the run's data messages, until it sends none for 2 s."""
    query = "&".join(f"{k}={v}" for k, v in page_query().items())
    messages = size = samples = 0
    first = last = None
    async with websockets.connect(f"{url}/stream?{query}", subprotocols=["hmcl", f"bearer.{token}"]) as ws:
        while True:
            try:
                raw = await asyncio.wait_for(ws.recv(), 2.0 if first else 60.0)
            except asyncio.TimeoutError:
                break
            message = json.loads(raw)
            if message["type"] == "idle" and first is not None:
                break
            if message["type"] != "data" or message["run_id"] != run_id:
                continue
            now = time.monotonic()
            first = first or now
            last = now
            messages, size, samples = messages + 1, size + len(raw), samples + len(message["t_s"])
    return {"messages": messages, "bytes": size, "samples": samples, "s": (last - first) if first else 0.0}


def main() -> None:
    token = "hmcl_" + secrets.token_urlsafe(32)
    with tempfile.TemporaryDirectory() as data_dir, serving(data_dir, token) as (_server, http):
        run_id = http.post("/runs", json={"protocol": "partial-91", "paced": True}).json()["run_id"]
        url = str(http.base_url).rstrip("/").replace("http://", "ws://")
        r = asyncio.run(read_stream(url, token, run_id))
    s = r["s"] or 1.0
    print(f"Live page stream ({page_query()['signals'].count(',') + 1} signals, {page_query()['rate_hz']} messages/s "
          f"asked, {page_query()['sample_hz']} samples/s asked), paced partial-91, {s:.1f} s read:")
    print(f"  {r['messages'] / s:.1f} messages/s, {r['samples'] / s:.0f} samples/s per signal, "
          f"{r['bytes'] / s / 1e3:.1f} kB/s, {r['bytes'] / max(r['messages'], 1) / 1e3:.2f} kB per message")


if __name__ == "__main__":
    main()
