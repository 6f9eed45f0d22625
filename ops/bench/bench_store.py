"""Store benchmark: recorder throughput with zero loss vs bare pyarrow, and DuckDB query
times over a 1M-interaction synthetic history. A script, not a test:

    python -m imrisk.ops.bench.bench_store [--events 20000] [--rows 1,64] [--interactions 1000000]

The recorder is run once per ``--rows`` value: each payload holds that many consecutive
Detections (1: one event a payload, as a detector or a farm worker sends; 64: what
`imrisk ingest --connect` sends by default). ``segments``: the CPU a small segment costs
(the recorder's flush of many streams), small form against full form, same run;
``flush``: a flush of 200 small streams, one directory fsync for all against one each;
``compaction``: a pass over a farm's partition, listed once against once per stream, and a
small segment read through `ParquetFile` against `read_table`. Prints
one JSON object. Timings swing ~2x between runs on a shared 2-core machine;
read the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import replace
from pathlib import Path

PUBLISHER = textwrap.dedent("""
    import sys, time
    from dataclasses import replace
    import zenoh
    from imrisk.schemas.transport.bus import Bus, BusConfig
    from imrisk.schemas.codec import MEDIA_TYPE, encode
    from imrisk.schemas.testing import example_events
    n, rows = int(sys.argv[2]), int(sys.argv[3])
    bus = Bus.open(BusConfig(connect=(sys.argv[1],)), component="bench")
    d = example_events("m-bench")["detection"]
    # encoded before the clock starts: the recorder's rate is measured, not this encoder's;
    # `rows` consecutive seqs a payload (1: one event each, as a detector sends; 64: as
    # `imrisk ingest --connect` sends)
    evs = [replace(d, source="cam-1", seq=i, interaction_id=i) for i in range(1, n + 1)]
    payloads = [encode(evs[i:i + rows] if rows > 1 else evs[i]) for i in range(0, n, rows)]
    pub = bus.session.declare_publisher("imrisk/m-bench/detection/cam-1", encoding=zenoh.Encoding(MEDIA_TYPE),
                                        congestion_control=zenoh.CongestionControl.BLOCK,
                                        reliability=zenoh.Reliability.RELIABLE)
    sys.stdin.readline()
    t0 = time.perf_counter()
    for p in payloads:
        pub.put(p)
    print(time.perf_counter() - t0, flush=True)
    sys.stdin.readline()
    pub.undeclare()
    bus.close()
""")


def bench_recorder(n: int, flush_events: int, flush_ms: float, rows: int = 1) -> dict:
    import pyarrow.parquet as pq

    from imrisk.consumers.services.recorder import Recorder
    from imrisk.schemas.intake import Admission
    from imrisk.schemas.transport.bus import Bus, BusConfig
    from imrisk.schemas.codec import to_table
    from imrisk.schemas.testing import example_events, loopback_endpoint
    from imrisk.storage import connect, query

    ep = loopback_endpoint()
    store = Path(tempfile.mkdtemp(prefix="bench-store-"))
    first = []
    with Bus.open(BusConfig(listen=(ep,)), component="recorder") as bus:
        # one source sends everything here: the default per-source budget (8 MiB/s, about
        # 2200 Detections/s) would drop the excess as over_rate; this measures the recorder
        rec = Recorder(bus, store, flush_events=flush_events, flush_ms=flush_ms,
                       admission=Admission(bytes_per_s=float(1 << 40), burst_bytes=float(1 << 40)))
        rec.start()
        orig = rec._on_sample

        def timed(sample):
            if not first:
                first.append(time.perf_counter())
            orig(sample)
        rec._sub.undeclare()
        rec._sub = bus.declare(bus.session.declare_subscriber("imrisk/*/*/*", timed))
        pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, ep, str(n), str(rows)], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
        time.sleep(2.0)
        pub.stdin.write("go\n"); pub.stdin.flush()
        pub_s = float(pub.stdout.readline())
        deadline = time.monotonic() + 300
        while rec.stats().get("stored", 0) < n and time.monotonic() < deadline:
            time.sleep(0.005)
        t_end = time.perf_counter()
        pub.stdin.write("quit\n"); pub.stdin.flush(); pub.wait()
        rec.close()
        st = rec.stats()
    stored = query(connect(store, dedupe=False), "SELECT count(*) AS n, count(DISTINCT seq) AS d FROM detections").to_pylist()[0]
    rec_s = t_end - first[0]

    # bare pyarrow: the same records, Arrow table + one Parquet file, fsynced
    d = example_events("m-bench")["detection"]
    evs = [replace(d, source="cam-1", seq=i, interaction_id=i) for i in range(1, n + 1)]
    t0 = time.perf_counter()
    table = to_table(evs)
    path = store / "bare.parquet"
    with open(path, "wb") as f:
        pq.write_table(table, f, compression="zstd")
        f.flush(); os.fsync(f.fileno())
    bare_s = time.perf_counter() - t0
    return {"events": n, "rows_per_payload": rows, "flush_events": flush_events, "flush_ms": flush_ms,
            "stored_rows": stored["n"], "stored_distinct": stored["d"], "lost": n - stored["d"],
            "gaps": st.get("intake.gaps", 0), "dropped_over_rate": st.get("intake.dropped.over_rate", 0),
            "segments": st.get("segments"),
            "publisher_s": round(pub_s, 3), "recorder_s": round(rec_s, 3),
            "recorder_events_per_s": round(n / rec_s), "bare_pyarrow_s": round(bare_s, 3),
            "bare_pyarrow_events_per_s": round(n / bare_s), "ratio_recorder_to_bare": round(bare_s / rec_s, 3),
            "mcap_bytes": sum(p.stat().st_size for p in (store / "recordings").glob("*.mcap"))}


def bench_segments(n: int = 200, rows: int = 10) -> dict:
    """CPU per small segment (`rows` events, fsync, rename, directory fsync), as a flush of
    many streams writes them: `write_segment`'s small form (snappy, no statistics, no
    dictionary) against the full form it used before (zstd, statistics, dictionary),
    interleaved, per kind; and the file sizes."""
    import pyarrow.parquet as pq

    from imrisk.schemas.codec import to_table
    from imrisk.schemas.testing import example_events
    from imrisk.storage import segments

    store = Path(tempfile.mkdtemp(prefix="bench-seg-"))
    ex = example_events("m-bench")
    out = {}
    for kind in ("detection", "outcome", "prediction"):
        table = to_table([replace(ex[kind], seq=i, interaction_id=i) for i in range(1, rows + 1)])
        cpu = {"small": 0.0, "full": 0.0}
        size = {}
        for r in range(4):  # interleaved rounds
            for form in ("small", "full"):
                small_rows = segments.SMALL_ROWS if form == "small" else 0  # 0: the full form at any size
                c0 = time.process_time()
                for i in range(n // 4):
                    path = store / kind / form / f"s{r}-{i}.parquet"
                    segments.write_segment(path, table, small_rows=small_rows)
                cpu[form] += time.process_time() - c0
                size[form] = path.stat().st_size
        assert pq.read_table(store / kind / "small" / "s0-0.parquet").equals(pq.read_table(store / kind / "full" / "s0-0.parquet"))
        out[kind] = {"rows": rows, "small_us": round(cpu["small"] / n * 1e6), "full_us": round(cpu["full"] / n * 1e6),
                     "cpu_ratio_small_to_full": round(cpu["small"] / cpu["full"], 3),
                     "small_bytes": size["small"], "full_bytes": size["full"]}
    return out


def bench_flush(streams: int = 200, rows: int = 4, rounds: int = 4) -> dict:
    """A flush of many small streams (a farm's workers, ``rows`` Detections each), CPU and
    wall time per segment: `SegmentWriter.flush` (one directory fsync for all, after the
    renames) against writing the same segments one by one, each syncing its directory (the
    flush before), interleaved rounds."""
    from imrisk.schemas.codec import arrow_schema, to_table
    from imrisk.schemas.testing import example_events
    from imrisk.storage import SegmentWriter, segments
    from imrisk.storage.layout import mission_dir, segment_name

    store = Path(tempfile.mkdtemp(prefix="bench-flush-"))
    d = example_events("m-bench")["detection"]
    cost = {"group": [0.0, 0.0], "each": [0.0, 0.0]}
    for r in range(rounds):
        evs = [replace(d, mission_id=f"m-{r}", source=f"w{s}", seq=q, interaction_id=q)
               for s in range(streams) for q in range(1, rows + 1)]
        table = to_table(evs)
        for form in ("group", "each"):
            root = store / form
            c0, w0 = time.process_time(), time.perf_counter()
            if form == "group":
                w = SegmentWriter(root, flush_events=10**9)
                w.add_table("detection", table)
                assert len(w.flush()) == streams
            else:
                meta = arrow_schema("detection").metadata
                for s in range(streams):
                    part = table.slice(s * rows, rows).replace_schema_metadata(meta)
                    segments.write_segment(mission_dir(root, "detection", f"m-{r}") / segment_name(f"w{s}", 1, rows), part)
            cost[form][0] += time.process_time() - c0
            cost[form][1] += time.perf_counter() - w0
    n = streams * rounds
    out = {f"{form}_{what}_us": round(v[i] / n * 1e6) for form, v in cost.items() for i, what in ((0, "cpu"), (1, "wall"))}
    out.update(streams=streams, rows=rows, cpu_ratio_group_to_each=round(cost["group"][0] / cost["each"][0], 3),
               wall_ratio_group_to_each=round(cost["group"][1] / cost["each"][1], 3))
    return out


def bench_compaction(streams: int = 100, files: int = 10, rows: int = 8) -> dict:
    """A compaction pass over a farm's partition (``streams`` sources of ``files`` small
    segments each), CPU: `compact_store` (the partition listed and checked once for all its
    streams) against the same merges with `compact` listing and checking the partition per
    stream, as passes did before; and a small segment read by `read_segment`
    (`ParquetFile`) against `pyarrow.parquet.read_table` (a dataset per file)."""
    import pyarrow.parquet as pq

    from imrisk.schemas.codec import to_table
    from imrisk.schemas.testing import example_events
    from imrisk.storage import segments
    from imrisk.storage.compaction import CompactionPolicy, compact, compact_store
    from imrisk.storage.layout import mission_dir, segment_name

    d = example_events("m-bench")["detection"]
    cpu = {}
    for form in ("once", "per_stream"):
        store = Path(tempfile.mkdtemp(prefix=f"bench-compact-{form}-"))
        md = mission_dir(store, "detection", "m-bench")
        md.mkdir(parents=True)
        for s in range(streams):
            for f in range(files):
                lo = f * rows + 1
                t = to_table([replace(d, source=f"w{s}", seq=q, interaction_id=q) for q in range(lo, lo + rows)])
                segments.write_segment(md / segment_name(f"w{s}", lo, lo + rows - 1), t, sync_dir=False)
        c0 = time.process_time()
        if form == "once":
            merged = len(compact_store(store, CompactionPolicy(grace_s=0.0, min_files=2)).merged)
        else:
            merged = sum(len(compact(store, "detection", "m-bench", source=f"w{s}", remove_small=False))
                         for s in range(streams))
        cpu[form] = time.process_time() - c0
        assert merged == streams, (form, merged)
    path = next(md.iterdir())
    reads = {}
    for form, read in (("read_segment", lambda: segments.read_segment(path, "detection", use_threads=False)),
                       ("read_table", lambda: pq.read_table(path, use_threads=False))):
        c0 = time.process_time()
        for _ in range(200):
            read()
        reads[form] = (time.process_time() - c0) / 200
    return {"streams": streams, "files_per_stream": files, "pass_cpu_s": round(cpu["once"], 3),
            "per_stream_listing_cpu_s": round(cpu["per_stream"], 3),
            "cpu_ratio_pass_to_per_stream": round(cpu["once"] / cpu["per_stream"], 3),
            "read_segment_us": round(reads["read_segment"] * 1e6), "read_table_us": round(reads["read_table"] * 1e6),
            "cpu_ratio_read_segment_to_read_table": round(reads["read_segment"] / reads["read_table"], 3)}


def _synthetic(store: Path, n: int, missions: int, seg_rows: int) -> None:
    """Detections, predictions and outcomes for n interactions, written with pyarrow."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    from imrisk.schemas.codec import arrow_schema
    from imrisk.storage.layout import mission_dir, segment_name

    rng = np.random.default_rng(1)
    per = n // missions
    for m in range(missions):
        mission = f"m-{m:03d}"
        iid = np.arange(1, per + 1, dtype=np.uint64)
        sig = np.abs(rng.normal(0, [0.01, 0.01, 0.01, 0.05, 0.05, 0.05], size=(per, 6)))
        p = 1 / (1 + np.exp(-(1.5 - 60 * sig[:, :3].sum(1))))
        succ = rng.random(per) < p
        cols = {"detection": {}, "prediction": {}, "outcome": {}}
        for kind in cols:
            for f in arrow_schema(kind):
                t = f.type
                if f.name in ("seq", "interaction_id", "detection_seq"):
                    a = pa.array(iid, t)
                elif f.name == "mission_id":
                    a = pa.array(np.full(per, mission), t)
                elif f.name == "source":
                    a = pa.array(np.full(per, {"detection": "cam-1", "prediction": "gnb-1", "outcome": "sim-1"}[kind]), t)
                elif f.name == "t_ns":
                    a = pa.array(1_700_000_000_000_000_000 + iid.astype(np.int64) * 1_000_000, t)
                elif f.name.startswith("sigma_"):
                    a = pa.array(sig[:, ["sigma_x_m", "sigma_y_m", "sigma_z_m", "sigma_roll_rad", "sigma_pitch_rad", "sigma_yaw_rad"].index(f.name)], t)
                elif f.name in ("p_success", "p_success_calibrated"):
                    a = pa.array(p, t)
                elif f.name == "p_failure":
                    a = pa.array(1 - p, t)
                elif f.name == "success":
                    a = pa.array(succ, t)
                elif f.name.endswith("qw"):
                    a = pa.array(np.ones(per), t)
                elif pa.types.is_fixed_size_list(t) or pa.types.is_list(t):
                    a = pa.nulls(per, t)
                elif pa.types.is_floating(t):
                    a = pa.array(np.zeros(per), t)
                elif pa.types.is_integer(t):
                    a = pa.array(np.ones(per, dtype=np.int64), t)
                elif pa.types.is_boolean(t):
                    a = pa.array(np.zeros(per, dtype=bool), t)
                else:
                    a = pa.array(np.full(per, {"status": "ok", "failure_mode": "none", "model_key": "o/t/c"}.get(f.name, "x")), t)
                cols[kind][f.name] = a
            table = pa.Table.from_pydict(cols[kind], schema=arrow_schema(kind))
            d = mission_dir(store, kind, mission)
            d.mkdir(parents=True, exist_ok=True)
            for off in range(0, per, seg_rows):
                part = table.slice(off, seg_rows)
                src = cols[kind]["source"][0].as_py()
                pq.write_table(part, d / segment_name(src, off + 1, off + part.num_rows), compression="zstd")


QUERIES = {
    "count_interactions": "SELECT count(*) FROM interactions",
    "interactions_to_arrow": "SELECT * FROM interactions",
    "calibration": """SELECT floor(p_success * 10) / 10 AS bin, count(*) AS n, avg(p_success) AS predicted,
                             avg(success::INT) AS observed FROM interactions WHERE success IS NOT NULL GROUP BY bin ORDER BY bin""",
    "failure_rate_by_sigma_band": """SELECT ntile(5) OVER (ORDER BY sigma_xyz_sum_m) AS band FROM interactions""",
    "count_detections": "SELECT count(*) FROM detections",
}


def bench_duckdb(n: int, missions: int, seg_rows: int, repeats: int) -> dict:
    from imrisk.storage import connect, query

    store = Path(tempfile.mkdtemp(prefix="bench-duck-"))
    t0 = time.perf_counter()
    _synthetic(store, n, missions, seg_rows)
    gen_s = time.perf_counter() - t0
    out = {"interactions": n, "missions": missions, "segment_rows": seg_rows, "generate_s": round(gen_s, 2)}
    for dedupe in (True, False):
        con = connect(store, dedupe=dedupe)
        for name, q in QUERIES.items():
            if name == "failure_rate_by_sigma_band":
                q = f"SELECT band, avg(1 - success::INT) FROM ({q.replace('AS band', 'AS band, success')}) GROUP BY band"
            times = []
            for _ in range(repeats):
                t = time.perf_counter()
                query(con, q)
                times.append(time.perf_counter() - t)
            out[f"{name}{'' if dedupe else '_nodedupe'}_ms"] = round(1000 * min(times), 1)
        assert query(con, "SELECT count(*) AS n FROM interactions").to_pylist()[0]["n"] == (n // missions) * missions
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bench_store")
    p.add_argument("--events", type=int, default=20000)
    p.add_argument("--flush-events", type=int, default=1000)
    p.add_argument("--flush-ms", type=float, default=500)
    p.add_argument("--rows", default="1,64", help="rows per payload, one recorder run each (default 1,64)")
    p.add_argument("--interactions", type=int, default=1_000_000)
    p.add_argument("--missions", type=int, default=20)
    p.add_argument("--segment-rows", type=int, default=50_000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--quick", action="store_true", help="--events 5000 --interactions 100000 --repeats 2")
    a = p.parse_args(argv)
    if a.quick:
        a.events, a.interactions, a.repeats = 5000, 100_000, 2
    try:
        rows = [int(r) for r in a.rows.split(",")]
        if not rows or min(rows) < 1:
            raise ValueError
    except ValueError:
        p.error(f"--rows: comma-separated integers >= 1, got {a.rows!r}")
    rec = [bench_recorder(a.events, a.flush_events, a.flush_ms, r) for r in rows]
    res = {"recorder": rec[0] if len(rec) == 1 else rec, "segments": bench_segments(), "flush": bench_flush(),
           "compaction": bench_compaction(*((40, 8) if a.quick else (200, 20))),
           "duckdb": bench_duckdb(a.interactions, a.missions, a.segment_rows, a.repeats)}
    print(json.dumps(res, indent=2))
    return 0 if all(r["lost"] == 0 for r in rec) else 1


if __name__ == "__main__":
    raise SystemExit(main())
