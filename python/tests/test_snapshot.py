"""Done-when 2: `reset`, `snapshot`/`load` and archive files round-trip."""

import pytest

import fuzzylight as cityflow
from fuzzylight.envs import Protocol


def run(eng, protocol, start, end):
    """MaxPressure-like deterministic requests (the phase of the fullest approach) under the
    reference protocol, from engine time `start` to `end`."""
    for t in range(start, end):
        if t % 15 == 0:
            waiting = eng.get_lane_waiting_vehicle_count()
            for k, s in enumerate(protocol.signals):
                def score(p):
                    return sum(waiting[s["entering"][j]] for j in s["phase_lanes"][p])
                protocol.request(k, max(s["greens"], key=lambda p: (score(p), -p)))
        protocol.run(1)


def test_snapshot_load_continues_to_the_same_state(jinan1, tmp_path):
    eng = cityflow.Engine(str(jinan1))
    proto = Protocol(eng, eng.signals())
    run(eng, proto, 0, 1200)
    archive = eng.snapshot()
    saved_protocol = (list(proto.current), list(proto.requested), list(proto.stage),
                      list(proto.stage_steps))
    archive.dump(str(tmp_path / "a.archive"))
    at_save = eng.state_hash()
    run(eng, proto, 1200, 3600)
    hash_full, att_full = eng.state_hash(), eng.get_average_travel_time()
    log_full = eng.metrics()["log_att"]

    def restore(p):
        p.current, p.requested, p.stage, p.stage_steps = (list(x) for x in saved_protocol)

    # load into the same engine
    eng.load(archive)
    assert eng.state_hash() == at_save and eng.get_current_time() == 1200
    restore(proto)
    run(eng, proto, 1200, 3600)
    assert (eng.state_hash(), eng.get_average_travel_time()) == (hash_full, att_full)
    assert eng.metrics()["log_att"] == log_full

    # from the file, into a fresh engine
    other = cityflow.Engine(str(jinan1))
    other.load_from_file(str(tmp_path / "a.archive"))
    assert other.state_hash() == at_save
    p2 = Protocol(other, other.signals())
    restore(p2)
    run(other, p2, 1200, 3600)
    assert (other.state_hash(), other.get_average_travel_time()) == (hash_full, att_full)
    assert other.metrics()["log_att"] == log_full

    # Archive(engine) is snapshot()
    assert cityflow.Archive(other) is not None


def test_reset_restarts_the_episode(jinan1):
    eng = cityflow.Engine(str(jinan1))
    proto = Protocol(eng, eng.signals())
    run(eng, proto, 0, 900)
    first = (eng.state_hash(), eng.get_average_travel_time())
    order = eng.get_vehicles()
    eng.reset(seed=True)
    assert eng.get_current_time() == 0 and eng.get_vehicle_count() == 0
    proto.start()
    run(eng, proto, 0, 900)
    assert (eng.state_hash(), eng.get_average_travel_time()) == first
    assert eng.get_vehicles() == order
    # without reseeding, the random stream goes on: other priorities, so get_vehicles()
    # (priority order) lists the same vehicles in another order (on JiNan every first lane
    # is the only candidate, so the traffic itself does not change)
    eng.reset()
    proto.start()
    run(eng, proto, 0, 900)
    assert eng.get_vehicles() != order and sorted(eng.get_vehicles()) == sorted(order)
    # set_random_seed with the config's seed, then reset: the first episode again
    eng.set_random_seed(0)
    eng.reset()
    proto.start()
    run(eng, proto, 0, 900)
    assert eng.state_hash() == first[0] and eng.get_vehicles() == order


def test_a_damaged_or_foreign_archive_is_an_error(jinan1, tmp_path, jinan1_plan):
    eng = cityflow.Engine(str(jinan1))
    for _ in range(50):
        eng.next_step()
    path = tmp_path / "a.archive"
    eng.snapshot().dump(str(path))
    data = bytearray(path.read_bytes())
    bad = tmp_path / "bad.archive"
    for damage, message in [
        (lambda b: b[:10], "not a fuzzylight archive"),
        (lambda b: b[:-1], "checksum"),
        (lambda b: b[:40] + bytes([b[40] ^ 0xFF]) + b[41:], "checksum"),
    ]:
        bad.write_bytes(bytes(damage(data)))
        with pytest.raises(cityflow.LoadError, match=message) as e:
            eng.load_from_file(str(bad))
        assert str(bad) in str(e.value)
    with pytest.raises(cityflow.LoadError, match="missing.archive: cannot read"):
        eng.load_from_file(str(tmp_path / "missing.archive"))
    # an archive of another network does not load
    hz = tmp_path / "hz.json"
    import json
    cfg = json.loads(jinan1.read_text())
    cfg["dir"] = cfg["dir"].replace("jinan_3_4", "hangzhou_4_4")
    cfg["roadnetFile"] = "roadnet_4_4.json.gz"
    cfg["flowFile"] = "anon_4_4_hangzhou_real.json.gz"
    hz.write_text(json.dumps(cfg))
    other = cityflow.Engine(str(hz))
    with pytest.raises(cityflow.LoadError, match="another roadnet"):
        other.load_from_file(str(path))
    # the engine that failed to load is unchanged
    assert eng.get_current_time() == 50
