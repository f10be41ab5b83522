"""Checks a FuzzyLight hi-res event log with the `atspm` package (PyPI) against a reference.

Usage: atspm_check.py EVENTS.csv REFERENCE.json

The reference (written by deploy/tests/integration/event_log.rs from the world's own per-step
signal timeline, not from the log) holds every green interval: signal, phase, start, duration
(seconds) and whether it ended within the run, and the yellow change and red clearance
seconds. This script loads the log with `atspm.SignalDataProcessor`, runs its `timeline` and
`terminations` aggregations, and compares:

- the timeline's Green intervals (1 → 7) with the reference's ended greens, one for one:
  signal, phase, start and duration;
- the timeline's Yellow (8 → 9) and Red (10 → 11) intervals: one after each green whose
  yellow (red clearance) ended within the run, of the reference's yellow and red seconds;
- the terminations per signal and phase (atspm's counts of 4/5/6) with the reference's ended
  greens per signal, phase and termination kind.

Exit 0 and a summary line when everything matches; exit 1 naming the first differences; exit
3 when `atspm` cannot be imported (the caller decides whether that skips or fails).
"""

import collections
import datetime
import json
import sys


def main():
    if len(sys.argv) != 3:
        print("usage: atspm_check.py EVENTS.csv REFERENCE.json", file=sys.stderr)
        return 2
    events, reference = sys.argv[1], sys.argv[2]
    try:
        from atspm import SignalDataProcessor
    except Exception as e:  # noqa: BLE001 - any import failure means the package is unusable
        print(f"cannot import atspm: {e}", file=sys.stderr)
        return 3
    with open(reference) as f:
        ref = json.load(f)

    with SignalDataProcessor(
        raw_data=events,
        bin_size=15,
        verbose=0,
        aggregations=[
            {"name": "has_data", "params": {"no_data_min": 5, "min_data_points": 3}},
            {"name": "terminations", "params": {}},
            {"name": "timeline", "params": {"cushion_time": 1, "max_event_gap_seconds": None, "min_duration": 0}},
        ],
    ) as p:
        p.load()
        p.aggregate()
        loaded = p.conn.execute("SELECT COUNT(*) FROM raw_data").fetchone()[0]
        timeline = p.conn.execute(
            "SELECT DeviceId::VARCHAR, EventClass, EventValue, StartTime, Duration "
            "FROM timeline WHERE EventClass IN ('Green', 'Yellow', 'Red') "
            "ORDER BY DeviceId, EventClass, StartTime, EventValue"
        ).fetchall()
        terminations = p.conn.execute(
            "SELECT DeviceId::VARCHAR, Phase, PerformanceMeasure, SUM(Total)::BIGINT "
            "FROM terminations GROUP BY ALL ORDER BY ALL"
        ).fetchall()

    with open(events) as f:
        lines = sum(1 for _ in f) - 1
    problems = []
    if loaded != lines:
        problems.append(f"atspm loaded {loaded} events of {lines} lines")

    def ts(s):
        return datetime.datetime.fromisoformat(s)

    ended = [g for g in ref["greens"] if g["ended"]]
    want_green = sorted(
        (g["signal"], g["phase"], ts(g["start"]), round(g["duration"], 3)) for g in ended
    )
    got_green = sorted(
        (d, int(v), start, round(float(dur), 3))
        for d, cls, v, start, dur in timeline
        if cls == "Green" and dur is not None
    )
    if got_green != want_green:
        missing = sorted(set(want_green) - set(got_green))[:5]
        extra = sorted(set(got_green) - set(want_green))[:5]
        problems.append(
            f"greens: atspm has {len(got_green)}, the world {len(want_green)}; "
            f"the world's not in atspm: {missing}; atspm's not in the world: {extra}"
        )

    for cls, key, done in (("Yellow", "yellow_s", "yellow_done"), ("Red", "red_s", "red_done")):
        got = [
            (d, int(v), round(float(dur), 3))
            for d, c, v, _, dur in timeline
            if c == cls and dur is not None
        ]
        want_n = sum(1 for g in ended if g[done])
        bad = [x for x in got if x[2] != ref[key]]
        if len(got) != want_n or bad:
            problems.append(
                f"{cls}: {len(got)} intervals (want {want_n}), not {ref[key]} s: {bad[:5]}"
            )

    names = {5: "MaxOut", 6: "ForceOff", 4: "GapOut"}
    want_term = collections.Counter(
        (g["signal"], g["phase"], names[g["termination"]]) for g in ended
    )
    got_term = collections.Counter()
    for d, phase, measure, total in terminations:
        got_term[(d, int(phase), measure)] += int(total)
    if got_term != want_term:
        diff = {
            k: (got_term.get(k, 0), want_term.get(k, 0))
            for k in set(got_term) | set(want_term)
            if got_term.get(k, 0) != want_term.get(k, 0)
        }
        problems.append(f"terminations (atspm, world) differ: {sorted(diff.items())[:8]}")

    if problems:
        for p_ in problems:
            print(p_, file=sys.stderr)
        return 1
    phases = len({(g[0], g[1]) for g in want_green})
    print(
        f"OK: {loaded} events; {len(got_green)} greens on {phases} signal phases, "
        f"{sum(got_term.values())} terminations, yellow {ref['yellow_s']} s, "
        f"red {ref['red_s']} s, as the world's timeline"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
