"""Regression by replay: every committed golden log (tests/golden/*.mcap), replayed through
the PlannerCore, the OnboardCores and the SimCore, reproduces its recorded outputs exactly.

Generic: nothing here depends on what the logs contain. When behaviour changes on
purpose, re-record them with ``python -m tests.golden.rerecord`` (docs/logs.md).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from patrol.log import reader
from tests.golden import check, rerecord

LOGS = check.golden_logs()


def test_golden_logs_are_committed_and_small() -> None:
    assert {p.stem for p in LOGS} == set(rerecord.GOLDEN), "run python -m tests.golden.rerecord"
    for p in LOGS:
        assert p.stat().st_size < rerecord.MAX_BYTES, p.name


@pytest.mark.parametrize("path", LOGS, ids=[p.stem for p in LOGS])
def test_cores_reproduce_the_golden_log(path: Path) -> None:
    try:
        counts = check.replay(path)
    except check.Mismatch as exc:
        pytest.fail(
            f"{exc}\n(if this change of behaviour is intended: python -m tests.golden.rerecord)"
        )
    log = reader.read(path)
    # every recorded output was compared
    planner_out = sum(1 for r in log.records if r.topic.startswith("patrol/planner/"))
    planner_out += sum(1 for r in log.records if r.topic.endswith("/target"))
    assert counts.planner_outputs == planner_out
    assert counts.statuses == sum(1 for r in log.records if r.topic.endswith("/status"))
    assert counts.poses == sum(1 for r in log.records if r.topic.endswith("/pose"))
    assert counts.ticks > 0 and counts.statuses > 0


def _copy_with(src: Path, dst: Path, change: Callable[[str, dict], dict | None]) -> bool:
    """Copy a log, letting `change` rewrite the first message it returns non-None for."""
    done = False
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        w = Writer(out)
        w.start()
        for md in reader.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        ids: dict[int, int] = {}
        schema_ids: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.id not in ids:
                sid = 0
                if schema is not None:
                    if schema.id not in schema_ids:
                        schema_ids[schema.id] = w.register_schema(
                            schema.name, schema.encoding, schema.data
                        )
                    sid = schema_ids[schema.id]
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid)
            data = message.data
            if not done and channel.topic.startswith("patrol/"):
                new = change(channel.topic, json.loads(data))
                if new is not None:
                    data, done = json.dumps(new).encode(), True
            w.add_message(ids[channel.id], message.log_time, data, message.publish_time)
        w.finish()
    return done


def _perturb_draw(topic: str, doc: dict) -> dict | None:
    if topic == "patrol/planner/assignment":
        return {**doc, "draw": (doc["draw"] + 0.5) % 1.0}
    return None


def _perturb_mode(topic: str, doc: dict) -> dict | None:
    if topic.endswith("/status") and doc["stamp"] > 0:
        return {**doc, "mode": "hold" if doc["mode"] != "hold" else "transit"}
    return None


def _perturb_target(topic: str, doc: dict) -> dict | None:
    if topic.endswith("/target") and doc["stamp"] > 0:
        return {**doc, "target": [doc["target"][0] + 1e-6, doc["target"][1]]}
    return None


def _perturb_pose(topic: str, doc: dict) -> dict | None:
    if topic.endswith("/pose") and doc["stamp"] > 1.0:
        return {**doc, "x": doc["x"] + 1e-6}
    return None


@pytest.mark.parametrize("change", [_perturb_draw, _perturb_mode, _perturb_target, _perturb_pose])
def test_replay_detects_a_changed_output(change: Callable, tmp_path: Path) -> None:
    """The check has teeth: one changed draw, mode, target (by 1e-6 m) or pose fails it."""
    tried = False
    for path in LOGS:
        bad = tmp_path / path.name
        if not _copy_with(path, bad, change):
            continue
        tried = True
        with pytest.raises(check.Mismatch):
            check.replay(bad)
    assert tried, "no golden log has a message of this kind"
