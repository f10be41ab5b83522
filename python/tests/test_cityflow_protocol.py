"""Done-when 1 of the Python issue: scripts written against CityFlow's API only.

`maxpressure_run` is the reference protocol (CITYFLOW_MODEL.md, "Reference protocol") as the
research codebases write it against `cityflow.Engine`: MaxPressure every 15 s from
`get_lane_waiting_vehicle_count`, the 5 s phase-0 clearance, and the log-ATT computed in
Python from `get_lane_vehicles` (§1.13). With `import fuzzylight as cityflow` it must give
JiNan1's published 276.15 / 321.13 (log / engine ATT, real CityFlow, lane change off).
"""

import gzip

import fuzzylight as cityflow

from conftest import CONFORMANCE, find

# the benchmark's phases: 1 W+E through, 2 N+S through, 3 W+E left, 4 N+S left
PHASE_MOVES = {1: (("W", 1), ("E", 1)), 2: (("N", 1), ("S", 1)),
               3: (("W", 0), ("E", 0)), 4: (("N", 0), ("S", 0))}
# the road each approach's movements lead to: (approach, lane) -> downstream road
TURN = {  # lane 0 left, 1 straight, 2 right
    "W": {0: "N", 1: "E", 2: "S"}, "E": {0: "S", 1: "W", 2: "N"},
    "N": {0: "E", 1: "S", 2: "W"}, "S": {0: "W", 1: "N", 2: "E"},
}


def approach_road(x, y, d):
    return {"W": f"road_{x - 1}_{y}_0", "E": f"road_{x + 1}_{y}_2",
            "N": f"road_{x}_{y + 1}_3", "S": f"road_{x}_{y - 1}_1"}[d]


def exit_road(x, y, d):
    # the road leaving (x, y) towards d
    return {"E": f"road_{x}_{y}_0", "W": f"road_{x}_{y}_2",
            "N": f"road_{x}_{y}_1", "S": f"road_{x}_{y}_3"}[d]


def maxpressure_run(config, steps=3600):
    eng = cityflow.Engine(str(config), thread_num=1)
    inters = [(x, y) for x in range(1, 5) for y in range(1, 4)]
    ids = [f"intersection_{x}_{y}" for x, y in inters]
    entering = {}
    for (x, y), i in zip(inters, ids):
        entering[i] = [f"{approach_road(x, y, d)}_{k}" for d in "WENS" for k in range(3)]
    current = {i: 1 for i in ids}
    requested = dict(current)
    clearing = {i: -1 for i in ids}
    for i in ids:
        eng.set_tl_phase(i, 1)
    log_enter, log_leave = {}, {}
    prev = {i: set() for i in ids}
    for t in range(steps):
        if t % 15 == 0:
            waiting = eng.get_lane_waiting_vehicle_count()
            for (x, y), i in zip(inters, ids):
                def pressure(d, k):
                    down = exit_road(x, y, TURN[d][k])
                    return (waiting[f"{approach_road(x, y, d)}_{k}"]
                            - sum(waiting[f"{down}_{j}"] for j in range(3)))
                scores = {p: sum(pressure(d, k) for d, k in moves)
                          for p, moves in PHASE_MOVES.items()}
                requested[i] = max(scores, key=lambda p: (scores[p], -p))
        for i in ids:
            if clearing[i] < 0:
                if requested[i] != current[i]:
                    eng.set_tl_phase(i, 0)
                    clearing[i] = 0
            elif clearing[i] == 5:
                current[i] = requested[i]
                eng.set_tl_phase(i, current[i])
                clearing[i] = -1
        eng.next_step()
        for i in ids:
            if clearing[i] >= 0:
                clearing[i] += 1
        now = eng.get_current_time()
        lanes = eng.get_lane_vehicles()
        for i in ids:
            cur = set()
            for lane in entering[i]:
                cur.update(lanes[lane])
            for v in cur - prev[i]:
                log_enter.setdefault((v, i), now)
            for v in prev[i] - cur:
                log_leave[(v, i)] = now
            if not prev[i]:
                for v in cur:
                    log_leave[(v, i)] = now
            prev[i] = cur
    per_vehicle = {}
    for (v, i), enter in log_enter.items():
        per_vehicle[v] = per_vehicle.get(v, 0.0) + log_leave.get((v, i), 3600.0) - enter
    log_att = sum(per_vehicle.values()) / len(per_vehicle)
    return eng, log_att, eng.get_average_travel_time()


def test_maxpressure_through_the_cityflow_api_gives_jinan1_reference(jinan1):
    eng, log_att, engine_att = maxpressure_run(jinan1)
    assert round(log_att, 2) == 276.15, log_att
    assert round(engine_att, 2) == 321.13, engine_att
    # the engine's own log metric agrees with the one computed in Python
    assert abs(eng.metrics()["log_att"] - log_att) < 1e-9


def test_conformance_trace_through_distance_and_speed(jinan1):
    """The first ten vehicles of CityFlow's trace under the 30 s + 5 s plan, step by step."""
    path = find(CONFORMANCE / "cityflow", "trace_jinan1_fixed30y5_first10.csv")
    opener = gzip.open if path.suffix == ".gz" else open
    expected = {}
    with opener(path, "rt") as f:
        next(f)
        for line in f:
            t, v, drivable, dist, speed = line.strip().split(",")
            expected.setdefault(round(float(t)), {})[v] = (drivable, float(dist), float(speed))
    eng = cityflow.Engine(str(jinan1))
    ids = [f"intersection_{x}_{y}" for x in range(1, 5) for y in range(1, 4)]
    watched = [f"flow_{i}_0" for i in range(10)]
    compared = 0
    for s in range(400):
        k = s % 140
        phase = 1 + k // 35 if k % 35 < 30 else 0
        for i in ids:
            eng.set_tl_phase(i, phase)
        eng.next_step()
        t = round(eng.get_current_time())
        dist = eng.get_vehicle_distance()
        speed = eng.get_vehicle_speed()
        exp = expected.get(t, {})
        for v in watched:
            assert (v in dist) == (v in exp), (t, v)
            if v in exp:
                drivable, d, sp = exp[v]
                assert eng.get_vehicle_info(v)["drivable"] == drivable, (t, v)
                assert abs(dist[v] - d) < 1e-3 and abs(speed[v] - sp) < 1e-3, (t, v, dist[v], d)
                compared += 1
    assert compared > 1000, compared
