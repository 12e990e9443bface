"""Two logs of one run hold the same values: every channel's log times, and every field of every
instance message to the last bit, whatever the encoding (the JSON of version 0.1, protobuf now).

    python tests/log_equality.py OLD.mcap NEW.mcap     # prints the differences, exit 1 if any

Instance channels are compared field by field as float64 bit patterns (so -0.0 differs from 0.0,
and NaN equals only the same NaN), with the same log times; the other channels (Foxglove topics,
the status channel) by their decoded messages, each log's in its own encoding (JSON and protobuf
compared field by field: `_same`; a PNG image by its pixels), when both logs have the same message
type, else by their log times alone. A display topic written at another rate in one log (every step in 0.1, 50 Hz now) is
compared at the times both logs have, which must be all of the sparser one's.
"""

from __future__ import annotations

import base64
import io
import sys

import numpy as np
from PIL import Image

from cosim.record.reader import read_log


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _pixels(data) -> tuple:
    """A PNG file's size, mode and pixels (`data`: its bytes, or base64 text)."""
    image = Image.open(io.BytesIO(base64.b64decode(data) if isinstance(data, str) else data))
    image.load()
    return image.size, image.mode, image.tobytes()


def _same(x, y) -> bool:
    """Whether two decoded messages (or parts) say the same, each JSON (version 0.1's Foxglove topics:
    times as {sec, nsec}, bytes as base64 text) or protobuf (times as {seconds, nanos}, bytes as bytes,
    every field present, defaults included). A PNG image says the same when its pixels are the same
    (the encoder changed how it compresses them, never what they are)."""
    if isinstance(x, dict) and isinstance(y, dict) and x.get("format") == y.get("format") == "png" \
            and "data" in x and "data" in y:
        return _same({k: v for k, v in x.items() if k != "data"}, {k: v for k, v in y.items() if k != "data"}) \
            and _pixels(x["data"]) == _pixels(y["data"])
    if isinstance(x, dict) and isinstance(y, dict):
        rename = {"sec": "seconds", "nsec": "nanos"}
        x, y = ({rename.get(k, k): v for k, v in d.items()} for d in (x, y))
        for k in set(x) ^ set(y):        # a field one side leaves out: the other holds its default there
            if (x if k in x else y)[k] not in ([], 0, "", False, b""):
                return False
        return all(_same(x[k], y[k]) for k in set(x) & set(y))
    if isinstance(x, list) and isinstance(y, list):
        return len(x) == len(y) and all(map(_same, x, y))
    if isinstance(x, bytes) != isinstance(y, bytes):
        text, raw = (y, x) if isinstance(x, bytes) else (x, y)
        return isinstance(text, str) and base64.b64decode(text) == raw
    return x == y


def _same_messages(xs: list, ys: list) -> bool:
    return xs == ys or (len(xs) == len(ys) and all(map(_same, xs, ys)))


def differences(old_path, new_path, added=frozenset(), redrawn=frozenset()) -> list[str]:
    """What differs between the two logs' values (an empty list: nothing). `added`: topics the new log
    may have that the old one has not; `redrawn`: display topics whose messages changed on purpose,
    compared by their log times only."""
    old, new = read_log(old_path), read_log(new_path)
    out = []
    instances = {f"/{i['name']}" for i in new.instances}
    if set(old.channels) != set(new.channels) - set(added):
        out.append(f"topics differ: {sorted(set(old.channels) ^ (set(new.channels) - set(added)))}")
    for topic in sorted(set(old.channels) & set(new.channels)):
        a, b = old.channels[topic], new.channels[topic]
        same_times = np.array_equal(a.times_ns, b.times_ns)
        if topic in instances and not same_times:
            out.append(f"{topic}: log times differ ({len(a)} and {len(b)} messages)")
            continue
        if not same_times:          # a display topic at another rate: compare at the times both have
            shared = np.intersect1d(a.times_ns, b.times_ns)
            if len(shared) != min(len(a), len(b)):
                out.append(f"{topic}: the times of one log are not among the other's")
            elif a.schema_name == b.schema_name and topic not in redrawn:
                keep_a, keep_b = np.isin(a.times_ns, shared).tolist(), np.isin(b.times_ns, shared).tolist()
                if not _same_messages([m for m, k in zip(a.iter_messages(), keep_a) if k],
                                      [m for m, k in zip(b.iter_messages(), keep_b) if k]):
                    out.append(f"{topic}: messages differ at the times both logs have")
            continue
        if topic in instances:
            fields = (a.schema or {}).get("properties", {})
            if set(fields) != set((b.schema or {}).get("properties", {})):
                out.append(f"{topic}: fields differ")
                continue
            for name in fields:
                x, y = a.array(name), b.array(name)
                if x.shape != y.shape or not np.array_equal(_bits(x), _bits(y)):
                    out.append(f"{topic}.{name}: values differ")
        elif a.schema_name == b.schema_name and topic not in redrawn:
            if not _same_messages(list(a.iter_messages()), list(b.iter_messages())):
                out.append(f"{topic}: messages differ")
    return out


if __name__ == "__main__":
    found = differences(sys.argv[1], sys.argv[2])
    print("\n".join(found) or "same values")
    sys.exit(1 if found else 0)
