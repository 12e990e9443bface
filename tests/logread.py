"""Read a run's MCAP log back for tests: messages per topic, metadata, schemas.

Independent of the package's reader: mcap's own reader, JSON messages through `json`, protobuf
messages through mcap-protobuf-support's decoder (the protobuf library), each turned into a dict of
its fields (every field, set or not: proto3 leaves zeros out of the wire form). An instance
channel's block messages (a channel with ``scara_cosim.block_rows`` metadata) are turned into
their points here, from the fields' lengths in the channel's metadata: one dict per point with
``t`` in seconds and each point's log time, as one message per point would have been.
"""

import json
from pathlib import Path

from google.protobuf import descriptor_pb2
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def descriptor_files(descriptor_set: bytes) -> dict:
    """{file name: FileDescriptorProto} of a FileDescriptorSet, without the json_name that only some
    compilers fill in (protobuf readers derive it from the field name)."""
    files = {}
    for f in descriptor_pb2.FileDescriptorSet.FromString(descriptor_set).file:
        for m in f.message_type:
            for field in m.field:
                field.ClearField("json_name")
        files[f.name] = f
    return files


def as_dict(message) -> dict:
    """A decoded protobuf message's fields as plain values (repeated fields as lists)."""
    out = {}
    for fd in message.DESCRIPTOR.fields:
        value = getattr(message, fd.name)
        repeated = fd.is_repeated if hasattr(fd, "is_repeated") else fd.label == fd.LABEL_REPEATED
        if fd.message_type is not None:
            value = [as_dict(v) for v in value] if repeated else as_dict(value)
        elif repeated:
            value = list(value)
        out[fd.name] = value
    return out


def schema_of(schema) -> dict:
    """A schema record as a dict: a jsonschema parsed; a protobuf one as {"name", "fields"} with each
    field's (number, type, repeated) from its FileDescriptorSet."""
    if schema.encoding == "jsonschema":
        return json.loads(schema.data)
    from google.protobuf import descriptor_pb2
    package, _, name = schema.name.rpartition(".")
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    message = next(m for f in fds.file if f.package == package for m in f.message_type if m.name == name)
    return {"name": schema.name, "fields": {f.name: (f.number, f.type, f.label == f.LABEL_REPEATED)
                                            for f in message.field}}


def decoder(channel, schema):
    """A function from a message's bytes to a dict, for the channel's encoding."""
    if channel.message_encoding == "json":
        return json.loads
    decode = DecoderFactory().decoder_for(channel.message_encoding, schema)
    return lambda data: as_dict(decode(data))


def points(channel, log_time: int, block: dict) -> list[tuple[int, dict]]:
    """The points (log time, dict) of one decoded block message of an instance channel."""
    lengths = {f["name"]: f.get("length") for f in json.loads(channel.metadata["scara_cosim.fields"])}
    t_ns = block["t_ns"]
    out = []
    for k, t in enumerate(t_ns):
        point = {"t": t / 1e9}
        for name, length in lengths.items():
            values = block[name]
            point[name] = values[k * length:(k + 1) * length] if length else values[k]
        out.append((log_time - (t_ns[-1] - t), point))
    return out


def read_log(path: Path) -> dict:
    """{'messages': {topic: [(log_time, dict)]} (an instance channel's: its points), 'metadata': {name:
    dict}, 'schemas': {topic: dict}, 'counts': {topic: n} messages from the summary, 'points': {topic:
    n} of the instance channels, 'raw': [(topic, log_time, bytes)]}."""
    out = {"messages": {}, "metadata": {}, "schemas": {}, "raw": [], "points": {}}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        channels = summary.channels
        out["counts"] = {channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        decoders = {}
        for cid, ch in channels.items():
            out["schemas"][ch.topic] = schema_of(summary.schemas[ch.schema_id])
            decoders[cid] = decoder(ch, summary.schemas[ch.schema_id])
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            decoded = decoders[channel.id](message.data)
            got = out["messages"].setdefault(channel.topic, [])
            if "scara_cosim.block_rows" in channel.metadata:
                got += points(channel, message.log_time, decoded)
                out["points"][channel.topic] = len(got)
            else:
                got.append((message.log_time, decoded))
            out["raw"].append((channel.topic, message.log_time, message.data))
        for md in reader.iter_metadata():
            out["metadata"][md.name] = dict(md.metadata)
    return out


def counted_messages(path: Path) -> dict[str, int]:
    """Messages per topic actually in the file, counted twice and checked: through the summary's
    chunk indexes (a seeking reader, CRCs validated) and record by record from the start (a
    streaming reader, which needs no index). Asserts the file is an indexed MCAP whose summary
    statistics and both counts agree; returns the count per topic."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, f"{path}: no summary section"
        assert summary.chunk_indexes or not summary.statistics.message_count, f"{path}: no chunk index"
        indexed: dict[str, int] = {}
        for _, channel, _ in reader.iter_messages(log_time_order=False):
            indexed[channel.topic] = indexed.get(channel.topic, 0) + 1
        stats = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    streamed = streamed_counts(path)
    nonzero = {t: n for t, n in stats.items() if n}
    assert indexed == streamed == nonzero, (path, indexed, streamed, nonzero)
    return indexed


def streamed_counts(path: Path) -> dict[str, int]:
    """Messages per topic, read record by record from the start (no index needed; CRCs checked)."""
    from mcap.reader import NonSeekingReader

    with open(path, "rb") as f:
        streamed: dict[str, int] = {}
        for _, channel, _ in NonSeekingReader(f, validate_crcs=True).iter_messages():
            streamed[channel.topic] = streamed.get(channel.topic, 0) + 1
    return streamed


def outcome_record(path: Path) -> dict[str, str]:
    """The log's ``outcome`` metadata record."""
    with open(path, "rb") as f:
        for md in make_reader(f).iter_metadata():
            if md.name == "outcome":
                return dict(md.metadata)
    raise AssertionError(f"{path}: no outcome record")
