"""Publish to / load from S3 (moto's server on 127.0.0.1) against the local baseline.

Run: ``python benchmarks/remote.py [--episodes-per-group 4] [--length 1000]``

Measures, in one run: publishing to S3 vs to a local folder, a second (idempotent) publish,
opening the remote dataset, loading one robot's selection cold (fetching its shards), warm (from
the cache) and from the local folder, and the bytes fetched against the dataset's size. The
server is in-process moto, so absolute S3 speeds are moto's, not a real bucket's; the ratios
that matter are bytes fetched per selection and warm-cache vs local. The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes-per-group", type=int, default=4)
    parser.add_argument("--length", type=int, default=1000)
    args = parser.parse_args()

    os.environ.update(AWS_ACCESS_KEY_ID="bench", AWS_SECRET_ACCESS_KEY="bench",
                      AWS_DEFAULT_REGION="us-east-1", HF_HUB_OFFLINE="1")
    import s3fs
    from moto.server import ThreadedMotoServer

    import locodata
    from locodata.dataset.remote import locator_of
    from locodata.dataset.synthetic import make_synthetic_dataset

    tmp = Path(tempfile.mkdtemp(prefix="locodata-bench-remote-"))
    robots = ["go1", "aliengo", "stoch3", "b2"]
    src = tmp / "pool"
    make_synthetic_dataset(src, robots=robots, terrains=["flat", "stairs:0.13", "stairs:0.17"],
                           episodes_per_group=args.episodes_per_group, length=args.length,
                           shard_size_mb=2.0)
    local = locodata.open(src)
    total_bytes = sum(s.bytes for s in local.manifest.shards)

    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    options = {"endpoint_url": f"http://{host}:{port}", "key": "bench", "secret": "bench"}
    s3fs.S3FileSystem(**options).mkdir("bench")
    try:
        _, t_pub_local = _timed(lambda: locodata.publish(src, f"file://{tmp / 'copy'}"))
        res, t_pub_s3 = _timed(lambda: locodata.publish(src, "s3://bench/pool",
                                                        storage_options=options))
        again, t_pub_again = _timed(lambda: locodata.publish(src, "s3://bench/pool",
                                                             storage_options=options))
        assert again.uploaded == []
        cache = tmp / "cache"
        remote, t_open = _timed(lambda: locodata.open("s3://bench/pool", cache_dir=cache,
                                                      storage_options=options))
        feats = list(local.features)

        def load(ds):
            sel = ds.select(robot="b2")
            cols, _ = sel.columns(feats)
            ds.release()
            return sel, cols

        (sel, _), t_cold = _timed(lambda: load(remote))
        fetched = locator_of(remote).fetched
        fetched_bytes = sum(s.bytes for s in remote.manifest.shards
                            if f"s3://bench/pool/{s.path}" in fetched)
        warm_ds = locodata.open("s3://bench/pool", cache_dir=cache, storage_options=options)
        _, t_warm = _timed(lambda: load(warm_ds))
        assert locator_of(warm_ds).fetched == []
        _, t_local = _timed(lambda: load(locodata.open(src)))
    finally:
        server.stop()

    mb = total_bytes / 1e6
    result = {
        "dataset_mb": round(mb, 2),
        "shards": len(local.manifest.shards),
        "frames": local.num_frames,
        "publish_s3_s": round(t_pub_s3, 3),
        "publish_local_s": round(t_pub_local, 3),
        "publish_s3_vs_local": round(t_pub_s3 / t_pub_local, 2),
        "republish_noop_s": round(t_pub_again, 3),
        "republish_uploaded": len(again.uploaded),
        "open_remote_s": round(t_open, 3),
        "selection_episodes": sel.num_episodes,
        "selection_shards_fetched": len(fetched),
        "selection_fetched_fraction_of_bytes": round(fetched_bytes / total_bytes, 3),
        "load_cold_s": round(t_cold, 3),
        "load_warm_cache_s": round(t_warm, 3),
        "load_local_s": round(t_local, 3),
        "warm_vs_local": round(t_warm / t_local, 2),
        "cold_vs_local": round(t_cold / t_local, 2),
        "uploaded_mb": round(res.uploaded_bytes / 1e6, 2),
    }
    for k, v in result.items():
        print(f"{k:40s} {v}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
