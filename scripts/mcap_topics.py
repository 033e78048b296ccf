#!/usr/bin/env python3
"""Reads a run.mcap with the `mcap` Python package and prints, as JSON, per topic its
schema name and encoding, message encoding, message count and whether its log times
never decrease; `total` is the number of messages read and `summary_total` the count in
the file's statistics. Every message must parse as JSON (exit 1 otherwise).

    python3 scripts/mcap_topics.py runs/uav_cluttered/run.mcap

Needs `python3 -m pip install mcap` (the tests use their own venv).
"""

import json
import sys

from mcap.reader import make_reader


def main(path):
    topics = {}
    total = 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is not None:
            for ch in summary.channels.values():
                sch = summary.schemas.get(ch.schema_id)
                topics[ch.topic] = {
                    "schema": sch.name if sch else "",
                    "schema_encoding": sch.encoding if sch else "",
                    "message_encoding": ch.message_encoding,
                    "count": 0,
                    "monotonic": True,
                    "last": 0,
                }
        for sch, ch, msg in reader.iter_messages(log_time_order=False):
            json.loads(msg.data)
            t = topics.setdefault(ch.topic, {
                "schema": sch.name if sch else "",
                "schema_encoding": sch.encoding if sch else "",
                "message_encoding": ch.message_encoding,
                "count": 0,
                "monotonic": True,
                "last": 0,
            })
            if t["count"] > 0 and msg.log_time < t["last"]:
                t["monotonic"] = False
            t["last"] = msg.log_time
            t["count"] += 1
            total += 1
    for t in topics.values():
        del t["last"]
    stats = summary.statistics if summary is not None else None
    print(json.dumps({
        "topics": topics,
        "total": total,
        "summary_total": stats.message_count if stats is not None else None,
    }, sort_keys=True))


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: mcap_topics.py FILE.mcap")
    main(sys.argv[1])
