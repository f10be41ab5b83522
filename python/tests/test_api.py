"""CityFlow's API semantics, call by call (CITYFLOW_MODEL.md §1.11 and CityFlow's engine.cpp):
return types, orders, the vehicle commands, and clear errors where CityFlow would crash."""

import json

import pytest

import fuzzylight as cityflow


def engine_at(config, steps, phase=1):
    eng = cityflow.Engine(str(config))
    for i in eng.signals():
        eng.set_tl_phase(i["id"], phase)
    for _ in range(steps):
        eng.next_step()
    return eng


def test_queries_types_orders_and_consistency(jinan1):
    # right turns only: queues spill back to the boundary, so some vehicles wait to enter
    eng = engine_at(jinan1, 900, phase=0)
    counts = eng.get_lane_vehicle_count()
    waiting = eng.get_lane_waiting_vehicle_count()
    lanes = eng.get_lane_vehicles()
    # std::map order: sorted lane ids; every lane of the roadnet (JiNan: 60 roads × 3)
    assert list(counts) == sorted(counts) == list(waiting) == list(lanes)
    assert all(isinstance(v, int) for v in counts.values())
    for lane, ids in lanes.items():
        assert counts[lane] == len(ids) and 0 <= waiting[lane] <= len(ids)
    speeds, dists = eng.get_vehicle_speed(), eng.get_vehicle_distance()
    assert list(speeds) == sorted(speeds) and set(speeds) == set(dists)
    running = eng.get_vehicles()
    assert set(running) == set(speeds) and len(running) == eng.get_vehicle_count()
    with_waiting = eng.get_vehicles(include_waiting=True)
    assert set(running) <= set(with_waiting) and len(with_waiting) > len(running)
    # waiting on a lane means slower than 0.1 m/s
    for lane, ids in lanes.items():
        assert waiting[lane] == sum(1 for v in ids if speeds[v] < 0.1)
    # the leader of each vehicle on a lane is the one ahead of it on that lane
    for lane, ids in lanes.items():
        for ahead, v in zip(ids, ids[1:]):
            assert eng.get_leader(v) == ahead
    assert isinstance(eng.get_current_time(), float) and eng.get_current_time() == 900.0
    assert isinstance(eng.get_average_travel_time(), float)


def test_vehicle_info(jinan1):
    eng = engine_at(jinan1, 900, phase=0)
    lanes = eng.get_lane_vehicles()
    lane, ids = next((lane, ids) for lane, ids in lanes.items() if ids)
    info = eng.get_vehicle_info(ids[0])
    assert list(info) == sorted(info)
    assert info["running"] == "1" and info["drivable"] == lane
    assert info["road"] == lane.rsplit("_", 1)[0]
    assert info["intersection"].startswith("intersection_")
    assert info["route"].startswith(info["road"] + " ") and info["route"].endswith(" ")
    assert info["distance"] == f"{eng.get_vehicle_distance()[ids[0]]:.6f}"
    waiting_only = set(eng.get_vehicles(include_waiting=True)) - set(eng.get_vehicles())
    assert eng.get_vehicle_info(next(iter(waiting_only))) == {"running": "0"}
    with pytest.raises(RuntimeError, match="Vehicle 'flow_0_99' not found"):
        eng.get_vehicle_info("flow_0_99")
    with pytest.raises(RuntimeError, match="not found"):
        eng.get_leader("nobody")


def test_set_vehicle_speed_lasts_one_step(jinan1):
    eng = engine_at(jinan1, 60)
    speeds = eng.get_vehicle_speed()
    # a free vehicle at full speed
    v = next(v for v, s in speeds.items() if s > 11 and eng.get_leader(v) == "")
    eng.set_vehicle_speed(v, 5.0)
    eng.next_step()
    # its next speed is the custom one, bounded by its deceleration (4.5 m/s² over 1 s)
    assert abs(eng.get_vehicle_speed()[v] - (11.111 - 4.5)) < 1e-9
    eng.next_step()
    # then it accelerates again (2 m/s²)
    assert abs(eng.get_vehicle_speed()[v] - (11.111 - 4.5 + 2)) < 1e-9
    with pytest.raises(RuntimeError, match="not found"):
        eng.set_vehicle_speed("flow_x", 1.0)


def test_set_vehicle_route(jinan1):
    eng = engine_at(jinan1, 30)
    info = {v: eng.get_vehicle_info(v) for v in eng.get_vehicles()}
    # a vehicle on road_0_1_0 (entering at intersection_1_1) that goes straight on
    v = next(v for v, i in info.items() if i.get("road") == "road_0_1_0" and
             i["route"].startswith("road_0_1_0 road_1_1_0"))
    lane = info[v]["drivable"]
    # it can only turn where its lane leads (one movement per lane): keep the straight lane,
    # re-route further on from road_1_1_0 to the north
    assert eng.set_vehicle_route(v, ["road_2_1_1"]) is True
    assert eng.get_vehicle_info(v)["route"] == "road_0_1_0 road_1_1_0 road_2_1_1 "
    assert eng.get_vehicle_info(v)["drivable"] == lane
    # an unknown road or vehicle, or a road its lane cannot reach: False, nothing changes
    assert eng.set_vehicle_route(v, ["no_such_road"]) is False
    assert eng.set_vehicle_route("flow_x_1", ["road_2_1_1"]) is False
    assert eng.set_vehicle_route(v, ["road_1_1_1"]) is False
    assert eng.get_vehicle_info(v)["route"] == "road_0_1_0 road_1_1_0 road_2_1_1 "
    # it drives the new route: in the left-turn lane of road_1_1_0 (phase 3 at
    # intersection_2_1 lets it go) onto road_2_1_1
    eng.set_tl_phase("intersection_2_1", 3)
    for _ in range(300):
        eng.next_step()
        i = eng.get_vehicle_info(v) if v in eng.get_vehicles(include_waiting=True) else None
        if i is None or i.get("road") == "road_2_1_1":
            break
        if i.get("road") == "road_1_1_0":
            assert i["drivable"] == "road_1_1_0_0"
    assert i is not None and i["road"] == "road_2_1_1"


def test_push_vehicle(jinan1):
    eng = engine_at(jinan1, 10)
    before = eng.get_vehicles(include_waiting=True)
    vid = eng.push_vehicle({"maxSpeed": 8.0, "length": 4.0, "speed": 0.0}, ["road_0_1_0", "road_1_1_0"])
    assert vid == "manually_pushed_0"
    assert eng.get_vehicle_info(vid) == {"running": "0"}
    assert set(eng.get_vehicles(include_waiting=True)) == set(before) | {vid}
    seen = False
    for _ in range(200):
        eng.next_step()
        speeds = eng.get_vehicle_speed()
        if vid in speeds:
            seen = True
            assert speeds[vid] <= 8.0 + 1e-9
    assert seen
    assert vid not in eng.get_vehicles(include_waiting=True)  # it finished its two roads
    assert eng.push_vehicle({}, ["road_0_1_0", "road_1_1_0"]) == "manually_pushed_1"
    with pytest.raises(ValueError, match="no road \"nope\""):
        eng.push_vehicle({}, ["nope"])
    with pytest.raises(ValueError, match="maxNegAcc must be positive"):
        eng.push_vehicle({"maxNegAcc": 0.0}, ["road_0_1_0"])


def test_set_tl_phase_errors(jinan1):
    eng = cityflow.Engine(str(jinan1))
    with pytest.raises(ValueError, match="no intersection \"nowhere\""):
        eng.set_tl_phase("nowhere", 1)
    with pytest.raises(ValueError, match="has 9 phases, so phase 9 does not exist"):
        eng.set_tl_phase("intersection_1_1", 9)
    eng.set_tl_phase("intersection_0_1", 3)  # a virtual intersection's light: ignored


def test_queries_have_no_side_effects(jinan1):
    quiet, busy = engine_at(jinan1, 0), engine_at(jinan1, 0)
    for _ in range(400):
        quiet.next_step()
        busy.next_step()
        busy.get_lane_vehicles()
        busy.get_vehicle_speed()
        busy.get_vehicles(include_waiting=True)
        busy.get_lane_waiting_vehicle_count()
    assert quiet.state_hash() == busy.state_hash()


def test_load_errors_name_the_file_and_the_place(tmp_path, jinan1):
    with pytest.raises(cityflow.LoadError, match="missing.json"):
        cityflow.Engine(str(tmp_path / "missing.json"))
    cfg = json.loads(jinan1.read_text())
    del cfg["interval"]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(cfg))
    with pytest.raises(cityflow.LoadError, match="bad.json.*interval"):
        cityflow.Engine(str(bad))
    cfg = json.loads(jinan1.read_text())
    cfg["flowFile"] = "nope.json"
    bad.write_text(json.dumps(cfg))
    with pytest.raises(cityflow.LoadError, match="nope.json"):
        cityflow.Engine(str(bad))
    with pytest.raises(ValueError, match="thread_num"):
        cityflow.Engine(str(jinan1), thread_num=0)
    assert isinstance(cityflow.LoadError("x"), RuntimeError)


def test_the_readme_example_runs(monkeypatch, capsys):
    """README.md's Python example, verbatim, from the repository root."""
    from conftest import REPO

    text = (REPO / "README.md").read_text()
    start = text.index("```python\nimport fuzzylight as cityflow")
    code = text[start + len("```python\n"):text.index("```", start + 10)]
    monkeypatch.chdir(REPO)
    exec(compile(code, "README.md", "exec"), {})
    att, waiting, state = capsys.readouterr().out.split()
    assert float(att) > 0 and int(waiting) >= 0 and len(state) == 16


def test_any_thread_num_gives_the_same_run(jinan1):
    """thread_num threads compute the vehicles' actions: the same state every step (the split
    itself, from 2048 running vehicles, is checked on a large grid in sim-world's tests)."""
    one = cityflow.Engine(str(jinan1), thread_num=1)
    three = cityflow.Engine(str(jinan1), thread_num=3)
    for eng in (one, three):
        for i in eng.signals():
            eng.set_tl_phase(i["id"], 1)
    for step in range(600):
        one.next_step()
        three.next_step()
        if step % 100 == 99:
            assert one.state_hash() == three.state_hash()
    assert one.get_vehicle_count() > 0
    assert one.get_vehicles() == three.get_vehicles()
    assert one.get_vehicle_speed() == three.get_vehicle_speed()
