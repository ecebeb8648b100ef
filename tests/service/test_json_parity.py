"""The orjson fast path of gdn_service.json_body.parse_json reads every body as the standard
library's json path does: the same document (types, float bits, key order) or the same 422."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from fastapi import HTTPException

from gdn_service import json_body


def _outcome(parse, body: bytes):
    try:
        return ("ok", _tagged(parse(body)))
    except HTTPException as exc:
        return ("error", exc.status_code, exc.detail)


def _tagged(doc) -> list:
    """The document as a flat token list with every value's type and float bits spelled out
    (0.0 ≠ −0.0, 1 ≠ 1.0); iterative, for the deeply nested bodies."""
    out: list = []
    stack = [doc]
    while stack:
        v = stack.pop()
        if isinstance(v, _End):
            out.append(v.token)
        elif isinstance(v, dict):
            out.append("{")
            stack.append(_End("}"))
            for k, x in reversed(list(v.items())):
                stack += [x, _End(("key", k))]
        elif isinstance(v, list):
            out.append("[")
            stack.append(_End("]"))
            stack += reversed(v)
        elif isinstance(v, float):
            out.append(("float", v.hex() if math.isfinite(v) else repr(v)))
        else:
            out.append((type(v).__name__, v))
    return out


class _End:
    def __init__(self, token):
        self.token = token


BODIES = [
    b'{"a": 1, "b": [1.5, -0.0, -0, 1e-400, 2.5e300, 0.1], "c": {"d": null, "e": true}}',
    b'{"a": 1, "a": 2}',
    b'{"x": {"y": [{"z": 1, "z": 1}]}}',
    b'{"a\\u0062": 1, "ab": 2}',  # the same key, escaped once
    b'{"s": "\\"a\\": 1, \\"a\\": 2", "a": 3}',  # key-like text inside a string value
    b'{"s": "]]]]]]]]]]", "t": "[[[[{{{{"}',
    b'{"n": NaN, "i": Infinity, "m": -Infinity}',
    b'{"big": 123456789012345678901234567890}',
    b'{"u64": 18446744073709551615, "i64": -9223372036854775808}',
    b'{"huge": 1e400}',
    b"[1, 18446744073709551616, -9223372036854775809, 18446744073709551615]",
    b'{"seed": 123456789012345678901}',
    b'{"f": 1.5e+16, "s": "e+"}',
    b'{"lone": "\\ud800"}',
    b"\xef\xbb\xbf" + b'{"bom": 1}',
    '{"utf16": 1}'.encode("utf-16"),
    b'{"bad": "\xff"}',
    b'{"trailing": 1,}',
    b'{"a": 1} {"b": 2}',
    b"",
    b"   ",
    b'"just a string"',
    b"[" * 100_000 + b"]" * 100_000,
    b"[" * 600 + b"]" * 600,
    b'{"f": ' + b"[" * 990 + b"]" * 990 + b"}",
    b'{"long": 0.12345678901234567890123}',
    b'{"k": 1, "k" : 2}',
    b'{"\xc3\xa9": 1, "\\u00e9": 2}',
]


@pytest.mark.parametrize("body", BODIES, ids=range(len(BODIES)))
def test_the_fast_path_reads_each_body_as_json_does(body):
    assert _outcome(json_body.parse_json, body) == _outcome(json_body._parse_json_strict, body)


def test_a_request_sized_body_takes_the_fast_path_with_the_same_document():
    rng = np.random.default_rng(0)
    body = json.dumps(
        {"points": rng.normal(0, 0.3, (2710, 3)).tolist(), "num_grasps": 100, "seed": 2**40}
    ).encode()
    assert json_body._fast_parse(body) is not json_body._SLOW
    assert _outcome(json_body.parse_json, body) == _outcome(json_body._parse_json_strict, body)


def test_random_documents_agree():
    rng = np.random.default_rng(1)
    keys = ["a", "b", "é", 'q"', "a\\", "[", "}"]

    def value(depth: int):
        kind = rng.integers(0, 6 if depth < 4 else 3)
        if kind == 0:
            return float(rng.normal() * 10.0 ** rng.integers(-30, 30))
        if kind == 1:
            return int(rng.integers(-(2**62), 2**62))
        if kind == 2:
            return str(rng.choice(keys))
        if kind == 3:
            return [value(depth + 1) for _ in range(rng.integers(0, 4))]
        pairs = [(str(rng.choice(keys)), value(depth + 1)) for _ in range(rng.integers(0, 4))]
        return pairs  # an object, maybe with repeated keys

    def dump(v) -> str:
        if isinstance(v, list) and v and isinstance(v[0], tuple):
            return "{" + ", ".join(f"{json.dumps(k)}: {dump(x)}" for k, x in v) + "}"
        if isinstance(v, list):
            return "[" + ",".join(dump(x) for x in v) + "]"
        return json.dumps(v)

    for _ in range(300):
        body = dump(value(0)).encode()
        assert _outcome(json_body.parse_json, body) == _outcome(json_body._parse_json_strict, body)
