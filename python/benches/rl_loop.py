"""The RL-style loop of the Python issue, from Python, against the CLI's in-process episode.

    python python/benches/rl_loop.py [--fuzzylight BIN] [--runs 5] [--out report.json]
    python python/benches/rl_loop.py --loop-only

The loop is what an RL environment over CityFlow does on JiNan1: every step it reads all
lanes' waiting counts (`get_lane_waiting_vehicle_count`); every 15 s it chooses each
intersection's phase by MaxPressure and runs the reference protocol's 5 s clearance through
`set_tl_phase`. Written against CityFlow's API only (`import fuzzylight as cityflow`); the
same script runs on CityFlow with `import cityflow`. The yardstick is
`fuzzylight bench --controller max-pressure` on JiNan1 (its episode's `wall_seconds`), run by
this script between the loop's runs; the report holds both (min / median / max over the runs),
their ratio and both log-ATTs, which must agree (276.15).
"""

import argparse
import gzip
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import fuzzylight as cityflow

REPO = Path(__file__).resolve().parents[2]
DATA = Path(os.environ.get("FUZZYLIGHT_DATASETS", REPO / "data")) / "cityflow" / "jinan_3_4"

# (x, y) of JiNan1's signals; per approach, the downstream road of lanes 0 (left), 1, 2
TURN = {"W": "NES", "E": "SWN", "N": "ESW", "S": "WNE"}


def approach(x, y, d):
    return {"W": f"road_{x - 1}_{y}_0", "E": f"road_{x + 1}_{y}_2",
            "N": f"road_{x}_{y + 1}_3", "S": f"road_{x}_{y - 1}_1"}[d]


def exit_road(x, y, d):
    return {"E": f"road_{x}_{y}_0", "W": f"road_{x}_{y}_2",
            "N": f"road_{x}_{y}_1", "S": f"road_{x}_{y}_3"}[d]


PHASES = {1: (("W", 1), ("E", 1)), 2: (("N", 1), ("S", 1)),
          3: (("W", 0), ("E", 0)), 4: (("N", 0), ("S", 0))}


def loop(config):
    """One episode; returns (seconds from the first step to the end, log-ATT)."""
    eng = cityflow.Engine(str(config), thread_num=1)
    inters = [(x, y) for x in range(1, 5) for y in range(1, 4)]
    ids = [f"intersection_{x}_{y}" for x, y in inters]
    # per intersection and phase: (entering lane, downstream lanes) of its two movements
    moves = []
    for x, y in inters:
        per = {}
        for p, mv in PHASES.items():
            per[p] = [(f"{approach(x, y, d)}_{k}",
                       [f"{exit_road(x, y, TURN[d][k])}_{j}" for j in range(3)]) for d, k in mv]
        moves.append(per)
    current = [1] * len(ids)
    requested = list(current)
    clearing = [-1] * len(ids)
    for i in ids:
        eng.set_tl_phase(i, 1)
    start = time.perf_counter()
    for t in range(3600):
        waiting = eng.get_lane_waiting_vehicle_count()
        if t % 15 == 0:
            for k, per in enumerate(moves):
                best, best_score = 1, None
                for p, mv in per.items():
                    score = sum(waiting[lane] - sum(waiting[d] for d in down) for lane, down in mv)
                    if best_score is None or score > best_score:
                        best, best_score = p, score
                requested[k] = best
        for k, i in enumerate(ids):
            if clearing[k] < 0:
                if requested[k] != current[k]:
                    eng.set_tl_phase(i, 0)
                    clearing[k] = 0
            elif clearing[k] == 5:
                current[k] = requested[k]
                eng.set_tl_phase(i, current[k])
                clearing[k] = -1
        eng.next_step()
        for k in range(len(ids)):
            if clearing[k] >= 0:
                clearing[k] += 1
    seconds = time.perf_counter() - start
    return seconds, eng.metrics()["log_att"], eng.get_average_travel_time()


def write_config(tmp):
    def find(name):
        for p in (DATA / name, DATA / (name + ".gz")):
            if p.exists():
                return p
        sys.exit(f"missing dataset file {DATA / name}(.gz)")

    roadnet, flow = find("roadnet_3_4.json"), find("anon_3_4_jinan_real.json")
    cfg = {"interval": 1.0, "seed": 0, "dir": str(DATA) + "/", "roadnetFile": roadnet.name,
           "flowFile": flow.name, "rlTrafficLight": True, "laneChange": False,
           "saveReplay": False}
    path = Path(tmp) / "jinan1.json"
    path.write_text(json.dumps(cfg))
    return path, roadnet, flow


def summary(xs):
    return {"min": min(xs), "median": statistics.median(xs), "max": max(xs)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fuzzylight", default=os.environ.get("FUZZYLIGHT_BIN", "fuzzylight"),
                    help="the fuzzylight binary (default: fuzzylight on PATH)")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", type=Path, help="also write the report (JSON) here")
    ap.add_argument("--loop-only", action="store_true",
                    help="run the loop once and print its seconds and log-ATT (for timing the "
                    "whole process, e.g. farm-bench ... --vs 'fuzzylight bench ...')")
    args = ap.parse_args()
    if args.loop_only:
        with tempfile.TemporaryDirectory() as tmp:
            config, _, _ = write_config(tmp)
            s, log_att, engine_att = loop(config)
        print(json.dumps({"python_loop_seconds": s, "log_att": log_att, "engine_att": engine_att}))
        return
    if args.runs < 1:
        ap.error("--runs must be at least 1")
    with tempfile.TemporaryDirectory() as tmp:
        config, roadnet, flow = write_config(tmp)
        py, cli, logs = [], [], set()
        for _ in range(args.runs):
            s, log_att, engine_att = loop(config)
            py.append(s)
            logs.add(round(log_att, 6))
            out = subprocess.run(
                [args.fuzzylight, "bench", "--controller", "max-pressure", "--roadnet",
                 str(roadnet), "--flow", str(flow), "--json"],
                check=True, capture_output=True, text=True).stdout
            r = json.loads(out)
            cli.append(r["wall_seconds"])
            logs.add(round(r["log_att"], 6))
    report = {
        "scenario": "JiNan1, MaxPressure every 15 s, 5 s clearance, 3600 steps",
        "python_loop_seconds": summary(py),
        "bench_episode_seconds": summary(cli),
        "ratio_median": statistics.median(py) / statistics.median(cli),
        "log_att": sorted(logs),
        "engine_att": engine_att,
        "runs": args.runs,
        "load_average": os.getloadavg(),
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    if len(logs) != 1:
        sys.exit(f"the loop and the bench disagree on the log-ATT: {sorted(logs)}")


if __name__ == "__main__":
    main()
