#!/usr/bin/env python3
"""Scale-out benchmark (issue 7; measures, asserts nothing).

1. Relit-tile throughput with 1 and 2 API replicas (`relume serve --no-worker`)
   behind a round-robin client: C client threads on keep-alive connections,
   request i going to replica i mod N, each request a new light (no cache hit),
   for a fixed time. Reported: requests/s, p50, p99, errors.
2. Upload-to-ready time of K captures uploaded at once with 1 and 2 workers
   (`relume worker`, one fit each at a time): from the first POST until every
   job has succeeded.

Every process shares one PostgreSQL database (created and dropped here) and one
blob store: an S3 bucket when --s3-endpoint is given (created here), else a
shared local folder (file://). Python stdlib only.

    benches/replicas.py --relume target/release/relume [--s3-endpoint http://127.0.0.1:PORT]
"""

import argparse
import http.client
import json
import os
import random
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
import uuid


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def psql(admin, sql):
    subprocess.run(["psql", admin, "-qAtc", sql], check=True, stdout=subprocess.DEVNULL)


class Cluster:
    """Replicas and workers on one database and one blob store."""

    def __init__(self, args, work):
        self.args, self.work = args, work
        self.db = "relume_bench_" + uuid.uuid4().hex
        psql(args.postgres, f"CREATE DATABASE {self.db}")
        self.db_url = args.postgres.rsplit("/", 1)[0] + "/" + self.db
        self.env = dict(os.environ, RUST_LOG="warn")
        if args.s3_endpoint:
            bucket = "relume-bench-" + uuid.uuid4().hex
            req = urllib.request.Request(f"{args.s3_endpoint}/{bucket}", method="PUT")
            urllib.request.urlopen(req).close()
            self.storage = f"s3://{bucket}/bench"
            self.env.update(
                AWS_ENDPOINT_URL=args.s3_endpoint,
                AWS_ALLOW_HTTP="true",
                AWS_ACCESS_KEY_ID="bench",
                AWS_SECRET_ACCESS_KEY="bench",
                AWS_REGION="us-east-1",
            )
        else:
            blobs = os.path.join(work, "blobs")
            os.makedirs(blobs)
            self.storage = "file://" + blobs
        self.procs = []

    def spawn(self, name, extra):
        data = os.path.join(self.work, name)
        os.makedirs(data, exist_ok=True)
        cmd = [self.args.relume, *extra, "--data", data, "--database-url", self.db_url,
               "--storage-url", self.storage, "--poll-secs", "0.1"]
        log = open(os.path.join(self.work, name + ".log"), "w")
        p = subprocess.Popen(cmd, env=self.env, stdout=subprocess.DEVNULL, stderr=log)
        self.procs.append(p)
        return p

    def replica(self, name):
        port = free_port()
        self.spawn(name, ["serve", "--no-worker", "--bind", f"127.0.0.1:{port}"])
        base = ("127.0.0.1", port)
        deadline = time.time() + 30
        while True:
            try:
                c = http.client.HTTPConnection(*base, timeout=2)
                c.request("GET", "/readyz")
                if c.getresponse().status == 200:
                    return base
            except OSError:
                pass
            if time.time() > deadline:
                raise SystemExit(f"{name} did not start")
            time.sleep(0.1)

    def stop(self, procs=None):
        for p in procs or self.procs:
            p.terminate()
        for p in procs or self.procs:
            p.wait(timeout=30)
        if procs is None:
            self.procs = []

    def close(self):
        self.stop()
        psql(self.args.postgres, f"DROP DATABASE IF EXISTS {self.db} WITH (FORCE)")


def request(base, method, path, body=None):
    c = http.client.HTTPConnection(*base, timeout=120)
    c.request(method, path, body=body)
    r = c.getresponse()
    data = r.read()
    c.close()
    return r.status, data


def synth(args, work, seed):
    out = os.path.join(work, f"capture-{seed}.zip")
    subprocess.run([args.relume, "synth", "--scene", "bumps", "--size", str(args.size), "--held", "0",
                    "--format", "jpeg", "--seed", str(seed), "-o", out], check=True,
                   stderr=subprocess.DEVNULL)
    with open(out, "rb") as f:
        return f.read()


def wait_jobs(base, jobs):
    while True:
        states = [json.loads(request(base, "GET", f"/v1/jobs/{j}")[1])["state"] for j in jobs]
        if all(s in ("succeeded", "failed") for s in states):
            assert all(s == "succeeded" for s in states), states
            return
        time.sleep(0.05)


def throughput(replicas, texture, levels, seconds, clients):
    """Relit 256² JPEG tiles, a new light per request, round robin over replicas."""
    lat, errors, counter = [], [0], [0]
    lock = threading.Lock()
    stop = time.time() + seconds
    level0 = levels[0]

    def client(k):
        rng = random.Random(k)
        conns = [http.client.HTTPConnection(*b, timeout=30) for b in replicas]
        mine = []
        while time.time() < stop:
            with lock:
                i = counter[0]
                counter[0] += 1
            x, y = rng.randrange(level0["tiles_x"]), rng.randrange(level0["tiles_y"])
            az, el = rng.uniform(0, 360), rng.uniform(20, 85)
            path = f"/v1/textures/{texture}/tiles/0/{x}/{y}/relit.jpg?light={az:.4f}:{el:.4f}&quality=90"
            c = conns[i % len(conns)]
            t0 = time.perf_counter()
            try:
                c.request("GET", path)
                r = c.getresponse()
                r.read()
                ok = r.status == 200
            except OSError:
                ok = False
                conns[i % len(conns)] = http.client.HTTPConnection(*replicas[i % len(conns)], timeout=30)
            dt = time.perf_counter() - t0
            if ok:
                mine.append(dt)
            else:
                with lock:
                    errors[0] += 1
        with lock:
            lat.extend(mine)

    threads = [threading.Thread(target=client, args=(k,)) for k in range(clients)]
    t0 = time.time()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.time() - t0
    lat.sort()
    pct = lambda q: lat[min(len(lat) - 1, int(q * len(lat)))] * 1000 if lat else float("nan")
    return len(lat) / wall, pct(0.5), pct(0.99), errors[0]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--relume", default="target/release/relume")
    ap.add_argument("--postgres", default="postgres://postgres@127.0.0.1:5432/postgres")
    ap.add_argument("--s3-endpoint", default=os.environ.get("RELUME_TEST_S3_ENDPOINT"))
    ap.add_argument("--size", type=int, default=1024, help="capture size (texels)")
    ap.add_argument("--seconds", type=float, default=10)
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--uploads", type=int, default=4)
    args = ap.parse_args()
    work = tempfile.mkdtemp(prefix="relume-bench-replicas-")
    cluster = Cluster(args, work)
    rows = []
    try:
        # One texture for the throughput runs, fitted by one worker.
        a = cluster.replica("replica-a")
        w = cluster.spawn("worker-0", ["worker"])
        st, body = request(a, "POST", "/v1/textures?name=bench", synth(args, work, 1))
        assert st == 202, body
        ids = json.loads(body)
        wait_jobs(a, [ids["job_id"]])
        cluster.stop([w])
        levels = json.loads(request(a, "GET", f"/v1/textures/{ids['texture_id']}")[1])["levels"]
        b = cluster.replica("replica-b")
        for n, reps in ((1, [a]), (2, [a, b])):
            # Warm each replica's archive index (not the tiles: every light is new).
            for r in reps:
                request(r, "GET", f"/v1/textures/{ids['texture_id']}/tiles/0/0/0")
            rps, p50, p99, err = throughput(reps, ids["texture_id"], levels, args.seconds, args.clients)
            rows.append(f"| relit 256² JPEG tiles, {args.clients} clients | {n} replica{'s' if n > 1 else ''} "
                        f"| {rps:.0f} req/s | p50 {p50:.1f} ms, p99 {p99:.1f} ms, {err} errors |")

        captures = [synth(args, work, 100 + i) for i in range(2 * args.uploads)]
        for n in (1, 2):
            workers = [cluster.spawn(f"worker-{n}-{k}", ["worker"]) for k in range(n)]
            time.sleep(1.0)  # let them connect
            batch = captures[(n - 1) * args.uploads:n * args.uploads]
            t0 = time.time()
            jobs = []
            for zip_bytes in batch:
                st, body = request(a, "POST", "/v1/textures", zip_bytes)
                assert st == 202, body
                jobs.append(json.loads(body)["job_id"])
            wait_jobs(a, jobs)
            dt = time.time() - t0
            cluster.stop(workers)
            for p in workers:
                cluster.procs.remove(p)
            rows.append(f"| {args.uploads} uploads of {args.size}² captures → ready | {n} worker{'s' if n > 1 else ''} "
                        f"| {dt:.1f} s | {dt / args.uploads:.2f} s per capture |")
    finally:
        cluster.close()
        shutil.rmtree(work, ignore_errors=True)
    storage = "S3 (moto)" if args.s3_endpoint else "a shared folder"
    print(f"PostgreSQL + {storage}, {os.cpu_count()} cores")
    print("| what | processes | result | detail |")
    print("|---|---|---|---|")
    for r in rows:
        print(r)


if __name__ == "__main__":
    sys.exit(main())
