"""Done-when 3 through the package: with `saveReplay: true` the engine writes CityFlow's
viewer files, equal to the real CityFlow's (data/conformance/cityflow/replay/), read the way
its viewer (frontend/script.js) reads them."""

import gzip
import json

import fuzzylight as cityflow

from conftest import CONFORMANCE, DATASETS, find, write_config


def read_text(path):
    opener = gzip.open if str(path).endswith(".gz") else open
    with opener(path, "rt") as f:
        return f.read()


def parse_line(line):
    """The viewer's reading: vehicles before `;` split at `,` (empty last item dropped), each
    at ` `; lights after it, roads at `,`, each a road id and one state per lane."""
    vehicles_part, lights_part = line.split(";")
    vehicles, order = {}, []
    for v in vehicles_part.split(","):
        if not v:
            continue
        f = v.split(" ")
        assert len(f) == 7, v
        vehicles[f[3]] = (float(f[0]), float(f[1]), float(f[2]), int(f[4]), float(f[5]), float(f[6]))
        order.append(f[3])
    lights = {}
    for r in lights_part.split(","):
        if r:
            f = r.split(" ")
            lights[f[0]] = f[1:]
    return vehicles, order, lights


def same_json(a, b, tol, at="roadnetLog"):
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        assert abs(a - b) <= tol, (at, a, b)
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), (at, len(a), len(b))
        for k, (x, y) in enumerate(zip(a, b)):
            same_json(x, y, tol, f"{at}[{k}]")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), (at, sorted(a), sorted(b))
        for k in a:
            same_json(a[k], b[k], tol, f"{at}.{k}")
    else:
        assert a == b, (at, a, b)


def test_jinan1_replay_equals_the_real_cityflows(tmp_path):
    d = DATASETS / "cityflow" / "jinan_3_4"
    config = write_config(tmp_path, find(d, "roadnet_3_4.json"),
                          find(d, "anon_3_4_jinan_real.json"), rl=False, replay=True)
    eng = cityflow.Engine(str(config))
    for _ in range(300):
        eng.next_step()
    del eng
    ref = CONFORMANCE / "cityflow" / "replay"
    same_json(json.loads((tmp_path / "roadnetLog.json").read_text()),
              json.loads(read_text(find(ref, "jinan1_plan_roadnetLog.json"))), 1e-9)
    ours = (tmp_path / "replay.txt").read_text().splitlines()
    theirs = read_text(find(ref, "jinan1_plan_300_replay.txt")).splitlines()
    assert len(ours) == len(theirs) == 300
    drawn = 0
    for step, (a, b) in enumerate(zip(ours, theirs)):
        (va, oa, la), (vb, ob, lb) = parse_line(a), parse_line(b)
        assert sorted(va) == sorted(vb), step
        assert oa == ob, step
        for vid, (x, y, h, lc, length, width) in va.items():
            bx, by, bh, blc, blength, bwidth = vb[vid]
            assert abs(x - bx) <= 0.01 and abs(y - by) <= 0.01, (step, vid, x, y, bx, by)
            assert abs(h - bh) <= 1e-6 and (lc, length, width) == (blc, blength, bwidth), (step, vid)
        assert la == lb, step
        drawn += len(va)
    assert drawn > 10_000


def test_save_replay_pauses_and_replay_file_redirects(tmp_path, capfd):
    d = DATASETS / "cityflow" / "jinan_3_4"
    config = write_config(tmp_path, find(d, "roadnet_3_4.json"),
                          find(d, "anon_3_4_jinan_real.json"), rl=False, replay=True)
    eng = cityflow.Engine(str(config))
    for _ in range(10):
        eng.next_step()
    eng.set_save_replay(False)
    for _ in range(5):
        eng.next_step()
    eng.set_save_replay(True)
    eng.next_step()
    # under the roadnet's own plan set_tl_phase is ignored with CityFlow's warning
    eng.set_tl_phase("intersection_1_1", 3)
    assert "please set rlTrafficLight to true" in capfd.readouterr().err
    # set_replay_file names a file relative to `dir`, as CityFlow does
    second = json.loads(config.read_text())["replayLogFile"] + ".second"
    eng.set_replay_file(second)
    for _ in range(3):
        eng.next_step()
    del eng
    assert len((tmp_path / "replay.txt").read_text().splitlines()) == 11
    assert len((tmp_path / "replay.txt.second").read_text().splitlines()) == 3

    # without saveReplay in the config both are refused with CityFlow's message
    plain = write_config(tmp_path, find(d, "roadnet_3_4.json"),
                         find(d, "anon_3_4_jinan_real.json"), name="plain.json")
    eng = cityflow.Engine(str(plain))
    eng.set_save_replay(True)
    eng.set_replay_file("x.txt")
    assert capfd.readouterr().err.count("saveReplay is not set to true in config file!") == 2
