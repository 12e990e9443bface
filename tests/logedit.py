"""Rewrite an MCAP log with deliberate damage, to show that each validation rule can fail."""

import json
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer


def rewrite(src: Path, dst: Path, edit=None, metadata=None) -> Path:
    """Copy `src` to `dst` through `edit(topic, index, log_time, message) -> (log_time, message) | None`.

    `index` counts the topic's messages from 0; returning None drops the message.
    `metadata(records)` may change the {name: {key: value}} metadata before it is written.
    """
    with open(src, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        items = [(ch.topic, ch.schema_id, msg.log_time, msg.data)
                 for _, ch, msg in reader.iter_messages(log_time_order=False)]
        records = {md.name: dict(md.metadata) for md in reader.iter_metadata()}
        schemas = {sid: (s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channels = {ch.topic: ch.schema_id for ch in summary.channels.values()}
    if metadata:
        metadata(records)
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="scara-cosim", library="test logedit")
        sid = {k: w.register_schema(name=n, encoding=e, data=d) for k, (n, e, d) in schemas.items()}
        cid = {t: w.register_channel(topic=t, message_encoding="json", schema_id=sid[s]) for t, s in channels.items()}
        counts: dict[str, int] = {}
        for topic, _, log_time, data in items:
            k = counts.get(topic, 0)
            counts[topic] = k + 1
            out = (log_time, json.loads(data))
            if edit is not None:
                out = edit(topic, k, log_time, out[1])
            if out is None:
                continue
            w.add_message(cid[topic], log_time=out[0], publish_time=out[0], data=json.dumps(out[1]).encode(),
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
    return edit
