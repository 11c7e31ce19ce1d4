#!/usr/bin/env python
"""Load and fault test of ``affordgrasp serve`` on loopback (bounded in requests and time).

1. Renders a few simulated RGB-D scenes (``affordgrasp scene``) and builds requests from them:
   the mask grounder (the target's part mask) and the offline knowledge reasoner, so every good
   request really plans.
2. Speed-up: the same good requests from ``--clients`` concurrent clients against the service with
   one worker (one request at a time) and with ``--workers`` workers, in this one run; reports the
   throughput ratio.
3. Faults: ``--requests`` requests from ``--clients`` clients against the multi-worker service, a mix
   of good requests, bad inputs (garbage and bomb images, NaN depth, wrong mask size, bad camera,
   missing field, unknown method, an over-limit Content-Length), slow uploads, uploads that stall
   past the body time limit, and clients that disconnect mid-request. Reports throughput, p50 / p99
   latency per kind, status codes, the number of 5xx (also counted in the server's access log) and
   the resident memory of the server's processes before and after.

    python scripts/load_test.py --out /tmp/load   # writes /tmp/load/load_test.json

Only 127.0.0.1 is contacted; the servers are started and stopped by this script.
"""

from __future__ import annotations

import argparse
import http.client
import io
import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter, defaultdict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from PIL import Image

HOST = "127.0.0.1"
SCENES = (("clutter", "mug", 7), ("single", "cup", 3), ("clutter", "spoon", 5))
INSTRUCTIONS = {"mug": "I want to drink some coffee", "cup": "I am thirsty", "spoon": "stir my tea",
                "hammer": "this nail is sticking out"}


# ----------------------------------------------------------------------------- requests

def multipart(fields: dict[str, str], files: dict[str, bytes]) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    out = io.BytesIO()
    for k, v in fields.items():
        out.write(f'--{boundary}\r\nContent-Disposition: form-data; name="{k}"\r\n\r\n{v}\r\n'.encode())
    for k, data in files.items():
        out.write(f'--{boundary}\r\nContent-Disposition: form-data; name="{k}"; filename="{k}"\r\n'
                  f"Content-Type: application/octet-stream\r\n\r\n".encode())
        out.write(data + b"\r\n")
    out.write(f"--{boundary}--\r\n".encode())
    return out.getvalue(), f"multipart/form-data; boundary={boundary}"


def _png(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return buf.getvalue()


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def render_scenes(out: Path) -> list[dict]:
    """Scenes on disk -> the files and fields of a good request for each."""
    scenes = []
    for setting, obj, seed in SCENES:
        d = out / f"scene_{setting}_{obj}_{seed}"
        if not (d / "scene.json").exists():
            subprocess.run([sys.executable, "-m", "affordgrasp", "scene", "--setting", setting, "--object", obj,
                            "--seed", str(seed), "--out", str(d)], check=True, stdout=subprocess.DEVNULL)
        meta = json.loads((d / "scene.json").read_text())
        target = next(o for o in meta["objects"] if o["is_target"])
        part = next(p for p in target["parts"] if p["name"] == target["task_part"])
        inst = np.asarray(Image.open(d / "instances.png"))
        obj_mask = _png(((inst == target["instance_id"]) * 255).astype(np.uint8))
        scenes.append({
            "files": {"rgb": (d / "rgb.png").read_bytes(), "depth": (d / "depth.npy").read_bytes(),
                      "camera": (d / "camera.json").read_bytes(), "object_mask": obj_mask,
                      "part_mask": (d / part["mask"]).read_bytes()},
            "fields": {"instruction": meta.get("instruction") or INSTRUCTIONS.get(obj, "hand me that"),
                       "objects": ",".join(sorted({o["category"] for o in meta["objects"]}))},
            "shape": inst.shape,
        })
    return scenes


def bad_requests(scene: dict) -> dict[str, tuple[dict, dict]]:
    """name -> (fields, files) of one bad input each."""
    h, w = scene["shape"]
    f, fl = scene["files"], scene["fields"]
    bomb = io.BytesIO()
    Image.new("1", (30000, 30000)).save(bomb, format="PNG", optimize=True)
    return {
        "bad_garbage_rgb": (fl, {**f, "rgb": b"\x89PNG\r\n\x1a\nnot really"}),
        "bad_bomb_rgb": (fl, {**f, "rgb": bomb.getvalue()}),
        "bad_nan_depth": (fl, {**f, "depth": _npy(np.full((h, w), np.nan, np.float32))}),
        "bad_mask_size": (fl, {**f, "part_mask": _png(np.full((10, 10), 255, np.uint8))}),
        "bad_camera": (fl, {**f, "camera": b'{"width": Infinity}'}),
        "bad_missing_depth": (fl, {k: v for k, v in f.items() if k != "depth"}),
        "bad_method": ({**fl, "method": "magic"}, f),
        "bad_depth_object_array": (fl, {**f, "depth": b"\x93NUMPY\x01\x00v\x00{'descr': '|O', 'fortran_order': "
                                                       b"False, 'shape': (4, 4), }" + b" " * 52 + b"\n"}),
    }


# ----------------------------------------------------------------------------- clients

def post(port: int, body: bytes, ctype: str, timeout_s: float = 120.0) -> tuple[int, dict]:
    conn = http.client.HTTPConnection(HOST, port, timeout=timeout_s)
    try:
        conn.request("POST", "/v1/plan", body=body, headers={"Content-Type": ctype})
        r = conn.getresponse()
        data = r.read()
        try:
            doc = json.loads(data)
        except ValueError:
            doc = {"raw": data[:200].decode("latin-1")}
        return r.status, doc
    finally:
        conn.close()


def raw_request(port: int, body: bytes, ctype: str, pieces: int, pause_s: float, stop_after: int | None = None,
                content_length: int | None = None, timeout_s: float = 120.0) -> tuple[int, dict]:
    """Send a request over a socket in ``pieces`` with ``pause_s`` between them; stop (close the socket)
    after ``stop_after`` pieces: a client that disconnects mid-request (status 0)."""
    s = socket.create_connection((HOST, port), timeout=timeout_s)
    try:
        head = (f"POST /v1/plan HTTP/1.1\r\nHost: {HOST}:{port}\r\nContent-Type: {ctype}\r\n"
                f"Content-Length: {content_length if content_length is not None else len(body)}\r\n"
                f"Connection: close\r\n\r\n").encode()
        s.sendall(head)
        step = max(1, len(body) // pieces)
        for i, k in enumerate(range(0, len(body), step)):
            if stop_after is not None and i >= stop_after:
                return 0, {}
            try:
                s.sendall(body[k:k + step])
            except OSError:  # the server answered early (e.g. 413 / 408) and closed
                break
            time.sleep(pause_s)
        data = b""
        while True:
            try:
                chunk = s.recv(65536)
            except OSError:
                break
            if not chunk:
                break
            data += chunk
        if not data:
            return -1, {}
        status = int(data.split(b" ", 2)[1])
        _, _, payload = data.partition(b"\r\n\r\n")
        try:
            return status, json.loads(payload)
        except ValueError:
            return status, {}
    finally:
        s.close()


# ----------------------------------------------------------------------------- server

def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def rss_tree_mb(pid: int) -> float:
    """Resident memory of a process and all its descendants (MiB), from /proc."""
    total, todo, seen = 0, [pid], set()
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
            for t in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (t / "children").read_text().split()]
        except (OSError, ValueError):
            continue
    return total / 1024


class Server:
    def __init__(self, workers: int, log_path: Path, body_timeout_s: float, max_queue: int):
        self.port = free_port()
        self.log_path = log_path
        env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1", "TOKENIZERS_PARALLELISM": "false"}
        env.pop("AFFORDGRASP_TOKEN", None)
        self.log = open(log_path, "wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "affordgrasp", "serve", "--host", HOST, "--port", str(self.port),
             "--workers", str(workers), "--body-timeout-s", str(body_timeout_s), "--max-queue", str(max_queue)],
            stdout=self.log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited: {log_path.read_text()[-2000:]}")
            try:
                c = http.client.HTTPConnection(HOST, self.port, timeout=2)
                c.request("GET", "/healthz")
                if c.getresponse().status == 200:
                    return
            except OSError:
                time.sleep(0.2)
        raise RuntimeError("the server did not come up in 120 s")

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        self.log.close()

    def access_statuses(self) -> Counter:
        c: Counter = Counter()
        for line in self.log_path.read_text(errors="replace").splitlines():
            if line.startswith("{"):
                try:
                    c[json.loads(line).get("status")] += 1
                except ValueError:
                    pass
        return c


# ----------------------------------------------------------------------------- phases

def pct(xs: list[float], q: float) -> float | None:
    return round(float(np.percentile(xs, q)), 1) if xs else None


def run_jobs(port: int, jobs: list[tuple[str, callable]], clients: int, deadline: float) -> list[dict]:
    results: list[dict] = []
    lock = threading.Lock()

    def one(job):
        kind, fn = job
        if time.monotonic() > deadline:
            return
        t0 = time.perf_counter()
        try:
            status, doc = fn(port)
        except OSError as e:
            status, doc = -1, {"error": f"client error: {e}"}
        rec = {"kind": kind, "status": status, "ms": (time.perf_counter() - t0) * 1e3,
               "error": doc.get("error") if isinstance(doc, dict) else None}
        with lock:
            results.append(rec)

    with ThreadPoolExecutor(clients) as ex:
        list(ex.map(one, jobs))
    return results


def good_job(scene):
    body, ctype = multipart(scene["fields"], scene["files"])
    return lambda port: post(port, body, ctype)


def _burn(n: int) -> float:
    t0 = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i
    return time.perf_counter() - t0


def cpu_parallelism(workers: int, n: int = 5_000_000) -> float:
    """What ``workers`` CPU-bound processes get on this machine now: the throughput of ``workers``
    parallel busy loops over one alone (``workers`` = all cores free; a shared machine gives less)."""
    import multiprocessing as mp

    one = _burn(n)
    with mp.get_context("spawn").Pool(workers) as pool:
        pool.map(_burn, [1000] * workers)  # started
        t0 = time.perf_counter()
        pool.map(_burn, [n] * workers)
        many = time.perf_counter() - t0
    return round(workers * one / many, 3)


def speedup(scenes, args, out: Path) -> dict:
    """The same good requests from ``--clients`` clients against 1 worker and ``--workers`` workers,
    in alternating rounds (so that load from elsewhere on the machine hits both alike)."""
    jobs = [("good", good_job(scenes[i % len(scenes)])) for i in range(args.speed_requests)]
    configs = (1, args.workers)
    servers = {w: Server(w, out / f"server_speed_w{w}.log", 30.0, max_queue=4 * args.clients) for w in configs}
    rounds: dict[int, list[dict]] = {w: [] for w in configs}
    try:
        for w, srv in servers.items():
            run_jobs(srv.port, [("warm", good_job(s)) for s in scenes] * w, w, time.monotonic() + 300)
        calib = []
        for _ in range(args.rounds):
            calib.append(cpu_parallelism(args.workers))
            for w in configs:
                t0 = time.perf_counter()
                r = run_jobs(servers[w].port, jobs, args.clients, time.monotonic() + args.max_seconds)
                wall = time.perf_counter() - t0
                lat = [x["ms"] for x in r]
                rounds[w].append({"requests": len(r), "wall_s": round(wall, 2),
                                  "throughput_rps": round(len(r) / wall, 3), "p50_ms": pct(lat, 50),
                                  "p99_ms": pct(lat, 99), "statuses": dict(Counter(x["status"] for x in r))})
    finally:
        for srv in servers.values():
            srv.stop()
    res = {f"workers_{w}": rounds[w] for w in configs}
    ratios = [b["throughput_rps"] / a["throughput_rps"] for a, b in zip(rounds[1], rounds[args.workers])]
    res["speedup_per_round"] = [round(x, 3) for x in ratios]
    res["speedup"] = round(float(np.median(ratios)), 3)
    res["cpu_parallelism_per_round"] = calib
    return res


def faults(scenes, args, out: Path) -> dict:
    rng = random.Random(args.seed)
    bad = {k: v for s in scenes[:1] for k, v in bad_requests(s).items()}
    srv = Server(args.workers, out / "server_faults.log", args.body_timeout_s, max_queue=4 * args.clients)
    try:
        run_jobs(srv.port, [("warm", good_job(s)) for s in scenes] * args.workers, args.workers,
                 time.monotonic() + 300)
        rss_before = rss_tree_mb(srv.proc.pid)
        jobs = []
        for _ in range(args.requests):
            u = rng.random()
            scene = rng.choice(scenes)
            if u < 0.40:
                jobs.append(("good", good_job(scene)))
            elif u < 0.75:
                name = rng.choice(sorted(bad))
                body, ctype = multipart(*bad[name])
                jobs.append((name, lambda port, b=body, c=ctype: post(port, b, c)))
            elif u < 0.80:
                jobs.append(("bad_too_large", lambda port: raw_request(
                    port, b"x" * 1000, "multipart/form-data; boundary=x", 1, 0.0, content_length=10**9)))
            elif u < 0.88:
                body, ctype = multipart(scene["fields"], scene["files"])
                jobs.append(("slow_upload", lambda port, b=body, c=ctype: raw_request(port, b, c, 8, 0.1)))
            elif u < 0.92:
                body, ctype = multipart(scene["fields"], scene["files"])
                jobs.append(("stalled_upload", lambda port, b=body, c=ctype: raw_request(
                    port, b, c, 2, args.body_timeout_s + 1.0)))
            else:
                body, ctype = multipart(scene["fields"], scene["files"])
                jobs.append(("disconnect", lambda port, b=body, c=ctype: raw_request(
                    port, b, c, 4, 0.05, stop_after=2)))
        t0 = time.perf_counter()
        r = run_jobs(srv.port, jobs, args.clients, time.monotonic() + args.max_seconds)
        wall = time.perf_counter() - t0
        time.sleep(1.0)
        rss_after = rss_tree_mb(srv.proc.pid)
        alive = srv.proc.poll() is None
    finally:
        srv.stop()
    by_kind = defaultdict(list)
    for x in r:
        by_kind[x["kind"]].append(x)
    kinds = {k: {"n": len(v), "statuses": dict(Counter(x["status"] for x in v)),
                 "p50_ms": pct([x["ms"] for x in v], 50), "p99_ms": pct([x["ms"] for x in v], 99),
                 "example_error": next((x["error"] for x in v if x["error"]), None)}
             for k, v in sorted(by_kind.items())}
    lat = [x["ms"] for x in r if x["status"] > 0]
    server_statuses = srv.access_statuses()
    return {
        "requests": len(r), "wall_s": round(wall, 2), "throughput_rps": round(len(r) / wall, 3),
        "p50_ms": pct(lat, 50), "p99_ms": pct(lat, 99),
        "client_5xx": sum(1 for x in r if x["status"] >= 500),
        "server_log_5xx": sum(n for s, n in server_statuses.items() if isinstance(s, int) and s >= 500),
        "bad_not_4xx": sum(1 for x in r if x["kind"].startswith("bad_") and not 400 <= x["status"] < 500),
        "server_alive_at_end": alive,
        "rss_mb_before": round(rss_before, 1), "rss_mb_after": round(rss_after, 1),
        "kinds": kinds,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="folder for scenes, server logs and load_test.json")
    p.add_argument("--clients", type=int, default=4, help="concurrent clients")
    p.add_argument("--workers", type=int, default=2, help="planner workers of the parallel service")
    p.add_argument("--requests", type=int, default=500, help="requests of the fault phase")
    p.add_argument("--speed-requests", type=int, default=48, help="good requests of each speed-up round")
    p.add_argument("--rounds", type=int, default=3, help="alternating speed-up rounds (1 worker, N workers)")
    p.add_argument("--body-timeout-s", type=float, default=2.0, help="server's body time limit (fault phase)")
    p.add_argument("--max-seconds", type=float, default=600.0, help="time bound of each phase (seconds)")
    p.add_argument("--seed", type=int, default=0, help="seed of the request mix")
    p.add_argument("--skip-speedup", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scenes = render_scenes(out)
    report = {"args": vars(args), "cpus": os.cpu_count(), "loadavg_start": os.getloadavg()}
    if not args.skip_speedup:
        report["speedup"] = speedup(scenes, args, out)
        print(json.dumps(report["speedup"], indent=1), flush=True)
    report["faults"] = faults(scenes, args, out)
    report["loadavg_end"] = os.getloadavg()
    (out / "load_test.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report["faults"], indent=1))
    f = report["faults"]
    ok = f["client_5xx"] == 0 and f["server_log_5xx"] == 0 and f["bad_not_4xx"] == 0 and f["server_alive_at_end"]
    print(f"{'PASS' if ok else 'FAIL'}: {f['requests']} requests, {f['client_5xx']} 5xx, "
          f"RSS {f['rss_mb_before']} -> {f['rss_mb_after']} MiB"
          + (f", speed-up x{report['speedup']['speedup']}" if "speedup" in report else ""))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
