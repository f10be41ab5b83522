"""Shared fixtures: CityFlow configs over the repository's datasets (data/), written to a
temporary directory. FUZZYLIGHT_DATASETS / FUZZYLIGHT_CONFORMANCE point elsewhere, as for the
Rust tests."""

import json
import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DATASETS = Path(os.environ.get("FUZZYLIGHT_DATASETS", REPO / "data"))
CONFORMANCE = Path(os.environ.get("FUZZYLIGHT_CONFORMANCE", REPO / "data" / "conformance"))


def find(base: Path, rel: str) -> Path:
    """`rel` under `base`, plain or gzip-compressed; a missing file fails the test."""
    for p in (base / rel, base / (rel + ".gz")):
        if p.exists():
            return p
    pytest.fail(f"data file {base / rel}(.gz) is missing")


def write_config(tmp: Path, roadnet: Path, flow: Path, rl: bool = True, replay: bool = False,
                 name: str = "config.json", **extra) -> Path:
    """A CityFlow config in `tmp` whose `dir` is the roadnet's directory."""
    assert roadnet.parent == flow.parent
    cfg = {
        "interval": 1.0,
        "seed": 0,
        "dir": str(roadnet.parent) + "/",
        "roadnetFile": roadnet.name,
        "flowFile": flow.name,
        "rlTrafficLight": rl,
        "laneChange": False,
        "saveReplay": replay,
    }
    if replay:
        cfg["roadnetLogFile"] = str(tmp / "roadnetLog.json")
        cfg["replayLogFile"] = str(tmp / "replay.txt")
        # CityFlow prefixes `dir`: make the names relative to it
        cfg["roadnetLogFile"] = os.path.relpath(cfg["roadnetLogFile"], roadnet.parent)
        cfg["replayLogFile"] = os.path.relpath(cfg["replayLogFile"], roadnet.parent)
    cfg.update(extra)
    path = tmp / name
    path.write_text(json.dumps(cfg))
    return path


@pytest.fixture
def jinan1(tmp_path):
    """JiNan1 (4×3 signals, anon_3_4_jinan_real) with rlTrafficLight true."""
    d = DATASETS / "cityflow" / "jinan_3_4"
    return write_config(tmp_path, find(d, "roadnet_3_4.json"), find(d, "anon_3_4_jinan_real.json"))


@pytest.fixture
def jinan1_plan(tmp_path):
    """JiNan1 under the roadnet's own plan (rlTrafficLight false)."""
    d = DATASETS / "cityflow" / "jinan_3_4"
    return write_config(tmp_path, find(d, "roadnet_3_4.json"), find(d, "anon_3_4_jinan_real.json"),
                        rl=False)
