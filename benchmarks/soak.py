"""Soak mode of the reliability suite: many fuzz cases, many kill points, a 10 GB dataset.

    python benchmarks/soak.py                      # full: >=10,000 cases, >=20 kills/command, 10 GB
    python benchmarks/soak.py --resume             # continue an interrupted soak (same --work)
    python benchmarks/soak.py --quick              # minutes: a smoke run of every phase

Phases (each resumable: finished pieces are recorded in WORK/soak-state.json):

- ``fuzz``: the hypothesis fuzzers of tests/reliability (test_fuzz_*.py), with fresh random
  cases (not CI's fixed ones) scaled to >= ``--fuzz`` cases in total;
- ``kill``: every command of tests/reliability/rel_scenarios.py killed with SIGKILL at
  ``--kills`` filesystem events and ``--timed-kills`` random wall-clock moments, each checked
  (absent / complete / resumable; sources untouched; the resumed result equals an
  uninterrupted run's);
- ``big``: a ``--gb`` GB dataset generated on the fly, then streamed through the loader in
  groups of ``--group-mb``; peak RSS of each process, against the RSS of just opening it.

The last line printed is one JSON object with every figure (docs/reliability.md records it).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
REL = REPO / "tests" / "reliability"
sys.path.insert(0, str(REL))

CI_FUZZ_TOTAL = 1040  # rel_settings.CI_CASES summed
FUZZ_NODES = [
    "test_fuzz_dataset.py::test_fuzz_dataset_files",
    "test_fuzz_inputs.py::test_fuzz_spec_files",
    "test_fuzz_inputs.py::test_fuzz_lerobot_import",
    "test_fuzz_inputs.py::test_fuzz_mcap_import",
    "test_fuzz_inputs.py::test_fuzz_rosbag_import",
]


class State:
    """The soak's progress on disk (rewritten after every finished piece)."""

    def __init__(self, path: Path, fresh: bool) -> None:
        self.path = path
        self.data = {} if fresh or not path.exists() else json.loads(path.read_text())

    def section(self, name: str) -> dict:
        return self.data.setdefault(name, {})

    def save(self) -> None:
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.data, indent=1, sort_keys=True))
        os.replace(tmp, self.path)


def log(msg: str) -> None:
    print(f"[soak {time.strftime('%H:%M:%S')}] {msg}", flush=True)


# ----------------------------------------------------------------------------------- fuzz
def run_fuzz(state: State, work: Path, total: int) -> None:
    sec = state.section("fuzz")
    scale = max(1.0, total / CI_FUZZ_TOTAL)
    for node in FUZZ_NODES:
        if node in sec:
            continue
        count_file = work / f"fuzz-{node.split('::')[1]}.json"
        env = dict(os.environ, LOCODATA_FUZZ_SCALE=f"{scale:.3f}", LOCODATA_FUZZ_RANDOM="1",
                   LOCODATA_FUZZ_COUNT_FILE=str(count_file), HF_HUB_OFFLINE="1")
        log(f"fuzz {node} x{scale:.2f}")
        started = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p",
                               "no:cacheprovider", str(REL / node)], env=env, cwd=REPO,
                              capture_output=True, text=True)
        counts = json.loads(count_file.read_text()) if count_file.exists() else {"total": 0}
        sec[node] = {"cases": counts["total"], "by_reader": counts.get("by_reader", {}),
                     "passed": done.returncode == 0,
                     "seconds": round(time.perf_counter() - started, 1),
                     "failure": "" if done.returncode == 0 else done.stdout[-4000:]}
        log(f"  {counts['total']} cases, {'ok' if done.returncode == 0 else 'FAILED'}")
        state.save()


# ----------------------------------------------------------------------------------- kill
def run_kills(state: State, work: Path, points: int, timed: int, seed: int) -> None:
    from rel_kill import KillFailure, check_kill_point, reference_run
    from rel_scenarios import build_sources, scenarios

    sec = state.section("kill")
    sources = work / "kill-sources"
    if not (sources / "setting.yaml").exists():
        shutil.rmtree(sources, ignore_errors=True)
        build_sources(sources)
    built = {"pool": sources / "pool", "pool_v1": sources / "pool-v1",
             "lerobot": sources / "pool-lerobot", "setting": sources / "setting.yaml"}
    for name, sc in scenarios(built).items():
        entry = sec.setdefault(name, {"points": {}})
        scratch = work / f"kill-{name}"
        started = time.perf_counter()
        events = reference_run(sc, scratch)  # re-run on resume: the reference is cheap
        wall = time.perf_counter() - started
        entry["events"] = events
        rng = random.Random(f"{seed}-{name}")
        plan = [("event", k) for k in sorted(rng.sample(range(1, events + 1), min(points,
                                                                                  events)))]
        plan += [("delay", round(rng.uniform(0.3, max(0.5, wall)), 3)) for _ in range(timed)]
        log(f"kill {name}: {events} events, {len(plan)} points")
        for how, at in plan:
            key = f"{how}:{at}"
            if key in entry["points"]:
                continue
            try:
                if how == "event":
                    res = check_kill_point(sc, scratch, kill_at=int(at))
                else:
                    res = check_kill_point(sc, scratch, delay=float(at))
                res["ok"] = True
            except KillFailure as exc:
                res = {"ok": False, "failure": str(exc)[:2000], "killed": True, "state": "FAIL"}
                log(f"  FAILED {key}: {str(exc)[:300]}")
            entry["points"][key] = res
            state.save()
        shutil.rmtree(scratch, ignore_errors=True)


# ------------------------------------------------------------------------------------ big
def run_big(state: State, work: Path, gb: float, group_mb: float) -> None:
    sec = state.section("big")
    root = work / "big"
    script = str(REL / "rel_bigdata.py")

    def phase(*args: str) -> dict:
        done = subprocess.run([sys.executable, script, *args], capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(done.stderr[-3000:])
        return json.loads(done.stdout.strip().splitlines()[-1])

    if "write" not in sec:
        log(f"big: writing {gb} GB (resumes where a previous run stopped)")
        sec["write"] = phase("write", str(root), "--gb", str(gb))
        state.save()
    if "stream" not in sec:
        log(f"big: streaming in groups of {group_mb} MB")
        sec["stream"] = phase("stream", str(root), "--group-mb", str(group_mb))
        state.save()
    if "validate" not in sec:
        log("big: validate (every shard hashed and checked)")
        code = ("import json, resource, sys, time, locodata; t = time.perf_counter();"
                " p = locodata.validate(sys.argv[1]);"
                " print(json.dumps({'errors': sum(x.severity == 'error' for x in p),"
                " 'seconds': round(time.perf_counter() - t, 1), 'peak_rss_mb': round("
                "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}))")
        done = subprocess.run([sys.executable, "-c", code, str(root)], capture_output=True,
                              text=True)
        sec["validate"] = json.loads(done.stdout.strip().splitlines()[-1])
        state.save()


# -------------------------------------------------------------------------------- summary
def summary(state: State, args: argparse.Namespace) -> dict:
    fuzz = state.data.get("fuzz", {})
    kill = state.data.get("kill", {})
    points = [p for s in kill.values() for p in s.get("points", {}).values()]
    per_command = {name: len(s.get("points", {})) for name, s in kill.items()}
    states: dict[str, int] = {}
    for p in points:
        states[p.get("state", "?")] = states.get(p.get("state", "?"), 0) + 1
    big = state.data.get("big", {})
    write, stream = big.get("write", {}), big.get("stream", {})
    logical_mb = write.get("logical_bytes", 0) / 1e6
    failures = sum(not p.get("ok") for p in points)
    return {
        "fuzz_cases": sum(v["cases"] for v in fuzz.values()),
        "fuzz_failed_tests": [k for k, v in fuzz.items() if not v["passed"]],
        "kill_points": len(points),
        "kill_points_per_command": per_command,
        "kills_survived": sum(bool(p.get("ok")) and bool(p.get("killed")) for p in points),
        "kill_failures": failures,
        "kill_states": states,
        "bytes_lost": 0 if not failures else None,
        "big_logical_gb": round(logical_mb / 1e3, 2),
        "big_disk_gb": round(write.get("disk_bytes", 0) / 1e9, 2),
        "big_frames": write.get("frames", 0),
        "write_peak_rss_mb": write.get("peak_rss_mb"),
        "open_rss_mb": stream.get("open_peak_rss_mb"),
        "stream_peak_rss_mb": stream.get("peak_rss_mb"),
        "stream_frames_per_s": round(stream["frames"] / stream["seconds"]) if stream else None,
        "stream_rss_over_data": round(stream["peak_rss_mb"] / logical_mb, 4) if stream and
        logical_mb else None,
        "stream_rss_over_open": round(stream["peak_rss_mb"] / stream["open_peak_rss_mb"], 2)
        if stream else None,
        "validate_big_errors": big.get("validate", {}).get("errors"),
        "validate_big_peak_rss_mb": big.get("validate", {}).get("peak_rss_mb"),
        "args": {"fuzz": args.fuzz, "kills": args.kills, "timed_kills": args.timed_kills,
                 "gb": args.gb, "group_mb": args.group_mb},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--work", type=Path, default=Path("soak-work"), help="scratch folder")
    p.add_argument("--resume", action="store_true", help="continue the soak in --work")
    p.add_argument("--only", default="fuzz,kill,big", help="phases to run")
    p.add_argument("--fuzz", type=int, default=10_000, help="fuzz cases in total (>=)")
    p.add_argument("--kills", type=int, default=20, help="SIGKILL event points per command")
    p.add_argument("--timed-kills", type=int, default=5, help="wall-clock kills per command")
    p.add_argument("--gb", type=float, default=10.0, help="size of the streamed dataset")
    p.add_argument("--group-mb", type=float, default=256.0, help="frame data per loader group")
    p.add_argument("--seed", type=int, default=0, help="kill point seed")
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    args = p.parse_args(argv)
    if args.quick:
        args.fuzz, args.kills, args.timed_kills, args.gb = 1100, 2, 1, 0.05
    if args.work.exists() and not args.resume:
        shutil.rmtree(args.work)
    args.work.mkdir(parents=True, exist_ok=True)
    state = State(args.work / "soak-state.json", fresh=not args.resume)
    phases = set(args.only.split(","))
    if "fuzz" in phases:
        run_fuzz(state, args.work, args.fuzz)
    if "kill" in phases:
        run_kills(state, args.work, args.kills, args.timed_kills, args.seed)
    if "big" in phases:
        run_big(state, args.work, args.gb, args.group_mb)
        shutil.rmtree(args.work / "big", ignore_errors=True)
    result = summary(state, args)
    print(json.dumps(result), flush=True)
    ok = not result["fuzz_failed_tests"] and not result["kill_failures"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
