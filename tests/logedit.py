"""Rewrite a run's log with deliberate damage, to show that each validation rule can fail."""

import copy
import json
from pathlib import Path

from mcap.writer import CompressionType, Writer
from orjson import dumps

from cosim.record.reader import Log


def rewrite(log: Log, dst: Path, edit=None, metadata=None) -> Path:
    """Write `log` (as read by cosim.log_reader) to `dst` through
    `edit(topic, index, log_time, message) -> (log_time, message) | None`.

    `index` counts the topic's messages from 0; returning None drops the message. The edit gets
    copies of the messages of the topics in `edit.topics` (set by `on` and `chain`), so `log`
    itself is never changed. `metadata(records)` may change a copy of the metadata before it is written.
    """
    decode = getattr(edit, "topics", set())
    records = copy.deepcopy(log.metadata)
    if metadata:
        metadata(records)
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="scara-cosim", library="test logedit")
        for topic, ch in log.channels.items():
            sid = w.register_schema(name=ch.schema_name, encoding="jsonschema", data=json.dumps(ch.schema).encode())
            cid = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            for k, (log_time, msg) in enumerate(zip(ch.log_times, ch.messages)):
                out = (log_time, copy.deepcopy(msg) if topic in decode else msg)
                if edit is not None:
                    out = edit(topic, k, log_time, out[1])
                if out is None:
                    continue
                w.add_message(cid, log_time=out[0], publish_time=out[0], data=dumps(out[1]),
                              sequence=k)
        for name, rec in records.items():
            w.add_metadata(name, rec)
        w.finish()
    return dst


def on(topic: str, index, change):
    """An edit applying `change(message)` (in place) to message(s) `index` (an int, range or callable) of `topic`."""
    def edit(t, k, log_time, msg):
        hit = index(k) if callable(index) else (k in index if isinstance(index, range) else k == index)
        if t == topic and hit:
            change(msg)
        return log_time, msg
    edit.topics = {topic}
    return edit


def chain(*edits):
    """One edit applying several in turn."""
    def edit(topic, k, log_time, msg):
        for e in edits:
            out = e(topic, k, log_time, msg)
            if out is None:
                return None
            log_time, msg = out
        return log_time, msg
    edit.topics = set().union(*(getattr(e, "topics", set()) for e in edits))
    return edit
