"""JSON messages of one shape, many at a time: the bytes orjson gives each message, from columns of numbers.

A log writes thousands of messages per simulated second that differ only in their numbers. Building
a dict per message and encoding it costs microseconds each; here a `Template` is the JSON text of one
prototype message with holes where the numbers go, and the numbers of a whole batch of messages are
turned into text in one orjson call per column block (`numbers`, `rows`), then spliced into the
template with bytes formatting. The result is byte for byte what ``orjson.dumps`` gives each message
(orjson formats a NumPy float64 exactly as a Python float: shortest round-trip digits).
"""

from __future__ import annotations

from typing import Callable, Mapping, Sequence

import numpy as np
import orjson

__all__ = ["Template", "numbers", "rows"]

_OPT = orjson.OPT_SERIALIZE_NUMPY
_MARK = b"\x00"        # orjson escapes a NUL inside strings, so a raw one in its output is always ours


def numbers(values) -> list[bytes]:
    """The JSON text of every element of a 1-D array (float64, int64 or bool), in order."""
    a = np.ascontiguousarray(values)
    if a.size == 0:
        return []
    return orjson.dumps(a, option=_OPT)[1:-1].split(b",")


def rows(block) -> list[bytes]:
    """The JSON text of each row of a 2-D array without its brackets: ``1.5,2.0,-0.0`` per row."""
    a = np.ascontiguousarray(block)
    if a.shape[0] == 0:
        return []
    if a.shape[1] == 0:
        return [b""] * a.shape[0]
    return orjson.dumps(a, option=_OPT)[2:-2].split(b"],[")


class Template:
    """The JSON text of a message shape with named holes.

    `build(hole)` returns the prototype message (dicts, lists, constants) with ``hole(name)`` where a
    value goes; a name may stand in several places. `fill` puts JSON text into the holes.
    """

    def __init__(self, build: Callable[[Callable[[str], orjson.Fragment]], object]):
        text = orjson.dumps(build(lambda name: orjson.Fragment(_MARK + name.encode() + _MARK)))
        parts = text.split(_MARK)
        self.names: list[str] = [p.decode() for p in parts[1::2]]
        self.text = b"%s".join(p.replace(b"%", b"%%") for p in parts[0::2])

    def fill(self, count: int, columns: Mapping[str, Sequence[bytes]]) -> list[bytes]:
        """`count` messages; ``columns[name][k]`` is the JSON text of hole `name` in message k."""
        if not self.names:
            return [self.text.replace(b"%%", b"%")] * count
        return list(map(self.text.__mod__, zip(*[columns[name] for name in self.names])))

