"""Read a run's MCAP log back for tests: messages per topic, metadata, schemas."""

import json
from pathlib import Path

from mcap.reader import make_reader


def read_log(path: Path) -> dict:
    """{'messages': {topic: [(log_time, dict)]}, 'metadata': {name: dict}, 'schemas': {topic: dict},
    'counts': {topic: n} from the summary, 'raw': [(topic, log_time, bytes)]}."""
    out = {"messages": {}, "metadata": {}, "schemas": {}, "raw": []}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        channels = summary.channels
        out["counts"] = {channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        for cid, ch in channels.items():
            out["schemas"][ch.topic] = json.loads(summary.schemas[ch.schema_id].data)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            out["messages"].setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
            out["raw"].append((channel.topic, message.log_time, message.data))
        for md in reader.iter_metadata():
            out["metadata"][md.name] = dict(md.metadata)
    return out
