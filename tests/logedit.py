"""Deliberate damage to a run's log, to show that each validation rule can fail.

`edited` changes an in-memory copy of a parsed `Log` (what validation reads), so a broken case
costs what its edit costs; only damage to the bytes themselves (the readable rule) needs a file,
and `rewrite` writes one.
"""

import base64
import copy
import json
from pathlib import Path

from mcap.writer import CompressionType, Writer
from orjson import dumps

from cosim.record.reader import Channel, Log


def _edited_messages(topic, ch, edit):
    """(log_times, messages) of channel `ch` through `edit`."""
    times, messages = [], []
    for k, (log_time, msg) in enumerate(zip(ch.log_times, ch.messages)):
        out = edit(topic, k, log_time, msg)
        if out is not None:
            times.append(out[0])
            messages.append(out[1])
    return times, messages


def edited(log: Log, edit=None, metadata=None) -> Log:
    """A copy of `log` as if written through `edit(topic, index, log_time, message) -> (log_time, message) | None`
    and read back: what `rewrite` then `read_log` give, without the file.

    `index` counts the topic's messages from 0; returning None drops the message; an edit changing a
    message returns a changed copy, never changes the one it is given. The edit sees the messages of
    the topics in `edit.topics` (every edit here says which: `on`, `drop`, `retime`, `chain`), and only those: the other topics keep their channels unread (and their cached arrays), so a
    case costs what its edit costs, not the decoding of every image. `log` itself is never changed.
    `metadata(records)` may change a copy of the metadata.
    """
    records = copy.deepcopy(log.metadata)
    if metadata:
        metadata(records)
    channels = dict(log.channels)
    for topic in (edit.topics if edit is not None else ()):
        ch = log.channels[topic]
        channels[topic] = Channel(topic, ch.schema, ch.schema_name, *_edited_messages(topic, ch, edit))
    # a rewritten file's summary counts what was written; the re-encoded file is undamaged
    return Log(log.path, channels, records, {t: getattr(c, "message_count", len(c)) for t, c in channels.items()}, [])


def _base64(value):
    """Bytes (a decoded protobuf image's data) as JSON writes them: base64 text, as version 0.1 did."""
    if isinstance(value, bytes):
        return base64.b64encode(value).decode("ascii")
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def rewrite(log: Log, dst: Path, edit=None, metadata=None) -> Path:
    """Write `log` (as read by cosim.record.reader) to `dst` through `edit` (see `edited`)."""
    touched = edit.topics if edit is not None else set()
    records = copy.deepcopy(log.metadata)
    if metadata:
        metadata(records)
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, enable_data_crcs=True)
        w.start(profile="scara-cosim", library="test logedit")
        for topic, ch in log.channels.items():
            sid = w.register_schema(name=ch.schema_name, encoding="jsonschema", data=json.dumps(ch.schema).encode())
            cid = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            for k, (log_time, msg) in enumerate(zip(ch.log_times, ch.messages)):
                out = (log_time, msg)
                if topic in touched:
                    out = edit(topic, k, log_time, msg)
                if out is None:
                    continue
                w.add_message(cid, log_time=out[0], publish_time=out[0], data=dumps(out[1], default=_base64),
                              sequence=k)
        for name, rec in records.items():
            w.add_metadata(name, rec)
        w.finish()
    return dst


def on(topic: str, index, change):
    """An edit applying `change(message)` (in place, to a copy) to message(s) `index` (an int, range or
    callable) of `topic`."""
    def edit(t, k, log_time, msg):
        hit = index(k) if callable(index) else (k in index if isinstance(index, range) else k == index)
        if t == topic and hit:
            msg = copy.deepcopy(msg)
            change(msg)
        return log_time, msg
    edit.topics = {topic}
    return edit


def drop(topic: str, index: int):
    """An edit leaving out message `index` of `topic`."""
    def edit(t, k, log_time, msg):
        return None if (t, k) == (topic, index) else (log_time, msg)
    edit.topics = {topic}
    return edit


def retime(topic: str, index: int, delta_ns: int):
    """An edit moving message `index` of `topic` by `delta_ns` in log time."""
    def edit(t, k, log_time, msg):
        return (log_time + delta_ns, msg) if (t, k) == (topic, index) else (log_time, msg)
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
    edit.topics = set().union(*(e.topics for e in edits))
    return edit
