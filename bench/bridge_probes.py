#!/usr/bin/env python3
"""Black-box probes of a scr-bridge binary, old or new, against its twin rig.

Each probe starts its own bridge process (loopback, a fixed token, a static folder with a
16 MB file), attacks it the way a flaky network or a careless page would, and reads the
result back from the protocol, the process (/proc) and the recordings (numpy). It speaks
only the documented protocol, so the same script measures the bridge before and after.

    python3 bench/bridge_probes.py --bridge target/release/scr-bridge --label after --out after.json
    python3 bench/bridge_probes.py --table before.json after.json   # the markdown table

Needs: websocket-client, numpy (a venv; see bench/README.md).
"""

import argparse
import glob
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
import websocket

TOKEN = "probe-0123456789ab"


class Bridge:
    """A scr-bridge process on an ephemeral port."""

    def __init__(self, exe, extra=(), ulimit=None):
        self.dir = tempfile.mkdtemp(prefix="probe-")
        static = os.path.join(self.dir, "static")
        os.makedirs(static)
        with open(os.path.join(static, "index.html"), "w") as f:
            f.write("<html>probe</html>")
        with open(os.path.join(static, "big.wasm"), "wb") as f:
            f.write(b"\x07" * (16 << 20))
        self.rec = os.path.join(self.dir, "rec")
        args = [exe, "--listen", "127.0.0.1:0", "--token", TOKEN, "--static-dir", static,
                "--recordings-dir", self.rec, *extra]
        if ulimit:
            args = ["bash", "-c", f'ulimit -n {ulimit} && exec "$0" "$@"', *args]
        self.err = open(os.path.join(self.dir, "stderr.log"), "w")
        self.p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=self.err, text=True)
        for line in self.p.stdout:
            if line.startswith("open http://"):
                self.host = line.split("//")[1].split("/")[0]
                break
        self.port = int(self.host.split(":")[1])

    def rss_mb(self):
        with open(f"/proc/{self.p.pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
        return float("nan")

    def log_lines(self):
        self.err.flush()
        with open(os.path.join(self.dir, "stderr.log")) as f:
            return sum(1 for _ in f)

    def recording(self, rid):
        return np.load(os.path.join(self.rec, f"{rid}.npz"))

    def stop(self):
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()


def client(b, role="control", host=None):
    ws = websocket.create_connection(f"ws://{b.host}/ws?token={TOKEN}", timeout=10,
                                     host=host or b.host, origin=f"http://{host or b.host}")
    ws.send(json.dumps({"v": 1, "type": "hello", "token": TOKEN, "role": role}))
    until(ws, "welcome")
    return ws


def until(ws, ty, timeout=10.0):
    """The next message of type `ty`; None on timeout or a closed socket."""
    end = time.time() + timeout
    while time.time() < end:
        ws.settimeout(max(0.01, end - time.time()))
        try:
            m = json.loads(ws.recv())
        except Exception:
            return None
        if m.get("type") == ty:
            return m
    return None


def climb(n, rate=0.005, peak=0.5):
    return [[0.001, min(0.001 + rate * (k + 1), peak), 0.001, 0.001] for k in range(n)]


def upload(ws, pid, plan):
    ws.send(json.dumps({"v": 1, "type": "upload_plan", "plan_id": pid, "dt": 0.02, "pressures": plan}))
    return until(ws, "validation", 30)


def execute(ws, pid):
    ws.send(json.dumps({"v": 1, "type": "execute", "plan_id": pid}))


def http(b, request, timeout=30):
    s = socket.create_connection(("127.0.0.1", b.port), timeout=timeout)
    s.sendall(request.encode())
    data = b""
    try:
        while True:
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    except socket.timeout:
        pass
    s.close()
    return int(data[9:12]) if len(data) >= 12 else 0


def p1_execute_then_leave(exe):
    b = Bridge(exe)
    obs = client(b, "observe")
    worst, streamed = 0, 0
    for i in range(20):
        c = client(b)
        upload(c, "p", climb(300))
        execute(c, "p")
        if i % 2:
            c.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
            c.sock.close()
        else:
            c.close()
        done = until(obs, "completed", 5)
        steps = done["steps"] if done else 0
        worst = max(worst, steps)
        streamed += steps > 1
    b.stop()
    return {"probe": "1 execute, then close or reset (20 tries)",
            "value": f"{streamed}/20 tries streamed on; worst {worst} steps ({worst * 20} ms) with nobody connected"}


def p2_slow_readers(exe):
    b = Bridge(exe)
    rss0 = b.rss_mb()
    socks = []
    for _ in range(100):
        s = socket.create_connection(("127.0.0.1", b.port))
        s.sendall(f"GET /big.wasm HTTP/1.1\r\nhost: {b.host}\r\n\r\n".encode())
        socks.append(s)
    time.sleep(3)
    rss = b.rss_mb()
    t0 = time.time()
    code = http(b, f"GET / HTTP/1.1\r\nhost: {b.host}\r\n\r\n")
    get = time.time() - t0
    silent = socket.create_connection(("127.0.0.1", b.port))
    silent.settimeout(15)
    t0 = time.time()
    try:
        closed = silent.recv(100) is not None
    except socket.timeout:
        closed = False
    head = f"closed after {time.time() - t0:.1f} s" if closed else "still open after 15 s"
    for s in socks:
        s.close()
    b.stop()
    return [{"probe": "2a 100 clients GET a 16 MB file, never read", "value": f"bridge memory +{rss - rss0:.0f} MB; a normal GET: HTTP {code} in {get:.2f} s"},
            {"probe": "2b a connection that sends nothing", "value": head}]


def p2_fd_limit(exe):
    b = Bridge(exe, ulimit=64)
    c = client(b)
    upload(c, "p", climb(200))
    execute(c, "p")
    lines0 = b.log_lines()
    socks = []
    for _ in range(200):
        try:
            socks.append(socket.create_connection(("127.0.0.1", b.port), timeout=1))
        except OSError:
            pass
    t0 = time.time()
    done = None
    while time.time() - t0 < 8 and done is None:
        c.send(json.dumps({"v": 1, "type": "heartbeat", "seq": 1}))
        done = until(c, "completed", 0.2)
    lines = b.log_lines() - lines0
    saved = bool(done and done.get("recording_id") and os.path.exists(os.path.join(b.rec, done["recording_id"] + ".npz")))
    for s in socks:
        s.close()
    b.stop()
    return {"probe": "2c ulimit -n 64, 200 idle connections during a run",
            "value": f"{lines} log lines in the run; recording {'saved' if saved else 'LOST'}"}


def p3_private(exe):
    b = Bridge(exe)
    rec = http(b, f"GET /recordings HTTP/1.1\r\nhost: {b.host}\r\n\r\n")
    evil = http(b, f"GET / HTTP/1.1\r\nhost: evil.example:{b.port}\r\n\r\n")
    up = http(b, f"GET /ws?token={TOKEN} HTTP/1.1\r\nhost: evil.example:{b.port}\r\nupgrade: websocket\r\nconnection: Upgrade\r\n"
                 "sec-websocket-version: 13\r\nsec-websocket-key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n", timeout=2)
    b.stop()
    return {"probe": "3 no token / Host: evil.example",
            "value": f"GET /recordings {rec}; GET / via evil.example {evil}; WebSocket via evil.example {up}"}


def p4_sigterm(exe):
    b = Bridge(exe, ["--heartbeat-timeout-ms", "60000"])
    c = client(b)
    upload(c, "p", climb(300, 0.01, 0.6))
    execute(c, "p")
    for _ in range(50):
        until(c, "telemetry")
    t0 = time.time()
    b.p.send_signal(signal.SIGTERM)
    b.p.wait(20)
    took = time.time() - t0
    files = glob.glob(os.path.join(b.rec, "*.npz"))
    if files:
        r = np.load(files[0])
        last = [float(r[f"commanded_p{i}"][-1]) for i in range(1, 5)]
        what = f"recording saved, last command {max(last):.3f} bar"
    else:
        what = "no recording, no ramp"
    return {"probe": "4 SIGTERM mid-plan (at ~0.5 bar)", "value": f"exit after {took * 1000:.0f} ms; {what}"}


def p6_plans(exe):
    b = Bridge(exe)
    c = client(b)
    bad = [[-0.123456789012345678] * 4 for _ in range(30000)]
    t0 = time.time()
    v = upload(c, "bad", bad)
    took = time.time() - t0
    rss0 = b.rss_mb()
    # 130000 steps (over the 30000-step limit), about 4 MB of JSON each.
    long = [[0.001] * 4 for _ in range(130000)]
    for i in range(8):
        upload(c, f"g{i}", long)
    rss = b.rss_mb()
    b.stop()
    return [{"probe": "6a a 30000-step plan, every value wrong (3.9 MB)",
             "value": f"validation after {took * 1000:.0f} ms, {len(v['violations']) if v else '?'} violations listed"},
            {"probe": "6b eight 4 MB plans (130000 steps, over the limit) uploaded", "value": f"bridge memory +{rss - rss0:.0f} MB"}]


def abort_at(c, level):
    while True:
        t = until(c, "telemetry")
        if t is None or t["commanded"][1] >= level:
            break
    c.send(json.dumps({"v": 1, "type": "abort"}))
    return until(c, "completed")


def p8_p11_ramp_and_rest(exe):
    b = Bridge(exe)
    c = client(b)
    upload(c, "up", climb(300, 0.02, 0.7))
    execute(c, "up")
    done = abort_at(c, 0.6)
    r = b.recording(done["recording_id"])
    cmd = np.stack([r[f"commanded_p{i}"] for i in range(1, 5)], 1)
    step = np.abs(np.diff(cmd, axis=0)).max()
    upload(c, "next", climb(20, 0.01, 0.1))
    execute(c, "next")
    second = b.recording(until(c, "completed")["recording_id"])
    p0 = float(second["p2"][0])
    b.stop()
    return [{"probe": "8 abort at 0.6 bar: largest step of the ramp to rest", "value": f"{step:.3f} bar per step (limit 0.1)"},
            {"probe": "11 the next run at once: its first measured pressure", "value": f"{p0:.3f} bar (rest 0)"}]


def p9_messages(exe):
    b = Bridge(exe)
    c = client(b)
    c.send('{"v":1,"type":"heartbeat","type":"vent"}')
    e = until(c, "error", 1.5)
    dup = f"error {e['code']}" if e else "accepted silently (read as vent)"
    upload(c, "p", climb(150, 0.005, 0.3))
    execute(c, "p")
    until(c, "telemetry")
    c.send('{"v":1,"type":"abort","force":true}')
    done = None
    while done is None:
        c.send(json.dumps({"v": 1, "type": "heartbeat", "seq": 1}))
        done = until(c, "completed", 0.2)
    unk = "the run aborted" if done["aborted"] else "refused, the run went on"
    big = client(b, "observe")
    try:
        big.send('{"v":1,"type":"vent","pad":"' + "x" * (20 << 20) + '"}')
        e = until(big, "error", 5)
        size = f"error {e['code']}" if e else "closed without a reason"
    except Exception as ex:
        size = f"connection failed ({type(ex).__name__})"
    b.stop()
    return {"probe": "9 duplicate `type` / unknown field on abort / 20 MB message",
            "value": f"{dup} / {unk} / {size}"}


def p10_observer_abort(exe):
    b = Bridge(exe, ["--heartbeat-timeout-ms", "60000"])
    c = client(b)
    o = client(b, "observe")
    upload(c, "p", climb(200, 0.005, 0.3))
    execute(c, "p")
    until(o, "telemetry")
    o.send(json.dumps({"v": 1, "type": "abort"}))
    e = until(o, "error", 0.5)
    done = until(c, "completed")
    b.stop()
    return {"probe": "10 an observer sends abort mid-run",
            "value": f"{'refused (' + e['code'] + '), ' if e else ''}run {'aborted after ' + str(done['steps']) + ' steps' if done['aborted'] else 'ran to its end'}"}


def p12_frozen(exe):
    b = Bridge(exe)
    c = client(b)
    o = client(b, "observe")
    upload(c, "p", climb(400, 0.002, 0.3))
    execute(c, "p")
    last_beat = time.time()
    for i in range(10):
        until(c, "telemetry")
        c.send(json.dumps({"v": 1, "type": "heartbeat", "seq": i}))
        last_beat = time.time()
    last_tel = last_beat
    while True:
        m = until(o, "telemetry", 3)
        if m is None:
            break
        last_tel = time.time()
    other = websocket.create_connection(f"ws://{b.host}/ws?token={TOKEN}", timeout=5)
    other.send(json.dumps({"v": 1, "type": "hello", "token": TOKEN, "role": "control"}))
    w = until(other, "welcome")
    b.stop()
    return {"probe": "12 a controller freezes mid-run (timeout 1 s)",
            "value": f"plan ran on {1000 * (last_tel - last_beat):.0f} ms after the last heartbeat; a new client gets {w['role'] if w else '?'}"}


PROBES = [p1_execute_then_leave, p2_slow_readers, p2_fd_limit, p3_private, p4_sigterm, p6_plans,
          p8_p11_ramp_and_rest, p9_messages, p10_observer_abort, p12_frozen]


def table(files):
    runs = [json.load(open(f)) for f in files]
    labels = [r["label"] for r in runs]
    print("| probe | " + " | ".join(labels) + " |")
    print("|---|" + "---|" * len(labels))
    for i, row in enumerate(runs[0]["rows"]):
        print(f"| {row['probe']} | " + " | ".join(r["rows"][i]["value"] for r in runs) + " |")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bridge", help="the scr-bridge binary to probe")
    ap.add_argument("--label", default="bridge")
    ap.add_argument("--out")
    ap.add_argument("--table", nargs="+", help="print the markdown table of these result files")
    ap.add_argument("--only", help="run only the probes whose function name contains this")
    a = ap.parse_args()
    if a.table:
        return table(a.table)
    rows = []
    for probe in [p for p in PROBES if not a.only or a.only in p.__name__]:
        try:
            r = probe(a.bridge)
        except Exception as e:  # a probe that breaks the bridge is a result too
            r = {"probe": probe.__name__, "value": f"probe failed: {type(e).__name__}: {e}"}
        for row in r if isinstance(r, list) else [r]:
            print(f"{row['probe']}: {row['value']}", flush=True)
            rows.append(row)
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"label": a.label, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    sys.exit(main())
