"""Routes whose body is JSON, read strictly: 415 unless the body is declared JSON, 422 (naming the
field and the reason) for a body that is not one plain JSON document.

FastAPI alone would answer a text/plain or form body as "not a valid dictionary", bad UTF-8 or
JSON nested too deep as a bare 400, and a key given twice by silently keeping its last value.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import HTTPException, Request, Response
from fastapi.routing import APIRoute


class _DuplicateKeys(dict):
    """A JSON object in which `key` appears more than once."""

    key: str


def _object_from_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    obj = dict(pairs)
    if len(obj) == len(pairs):
        return obj
    seen: set[str] = set()
    marked = _DuplicateKeys(obj)
    marked.key = next(k for k, _ in pairs if k in seen or seen.add(k))
    return marked


def _duplicate_key_path(document: Any) -> str | None:
    """Dotted path (as pydantic's, e.g. 'sampler.method') of a repeated key, or None."""
    stack: list[tuple[Any, str]] = [(document, "")]
    while stack:  # iterative: a document may be nested as deep as json allows
        node, path = stack.pop()
        if isinstance(node, _DuplicateKeys):
            return f"{path}.{node.key}" if path else node.key
        if isinstance(node, dict):
            children = node.items()
        elif isinstance(node, list):
            children = enumerate(node)
        else:
            continue
        for key, child in children:
            if isinstance(child, dict | list):
                stack.append((child, f"{path}.{key}" if path else str(key)))
    return None


def _invalid(field: str, reason: str) -> HTTPException:
    details = [{"field": field, "reason": reason}]
    return HTTPException(status_code=422, detail={"error": "invalid_request", "details": details})


def parse_json(body: bytes) -> Any:
    """One JSON document with no repeated keys, or an HTTPException 422 that says why not.

    JSON's NaN and Infinity tokens are parsed (as Python's json does), so the field that holds
    one is named by validation rather than the body refused as a whole.
    """
    saw_duplicate = False

    def object_hook(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        nonlocal saw_duplicate
        obj = _object_from_pairs(pairs)
        saw_duplicate |= isinstance(obj, _DuplicateKeys)
        return obj

    try:
        document = json.loads(body, object_pairs_hook=object_hook)
    except RecursionError:
        raise _invalid("body", "JSON nested too deeply") from None
    except UnicodeDecodeError as exc:
        raise _invalid("body", f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except ValueError as exc:  # JSONDecodeError, or an integer of more than 4300 digits
        # (the digit limit's advice, sys.set_int_max_str_digits, is for servers: cut)
        raise _invalid("body", f"not valid JSON: {str(exc).split(';')[0]}") from None
    if saw_duplicate:
        path = _duplicate_key_path(document)
        raise _invalid(path or "body", "key given more than once (which value is meant?)")
    return document


def check_content_type(content_type: str | None) -> None:
    """415 unless `content_type` is application/json or application/*+json."""
    media = (content_type or "").split(";", 1)[0].strip().lower()
    main, _, sub = media.partition("/")
    if main == "application" and (sub == "json" or sub.endswith("+json")):
        return
    reason = f"{media} is not accepted" if media else "missing"
    raise HTTPException(
        status_code=415,
        detail={
            "error": "unsupported_media_type",
            "details": [
                {"field": "content-type", "reason": f"{reason}: send the body as application/json"}
            ],
        },
    )


class _StrictJSONRequest(Request):
    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            self._json = parse_json(await self.body())
        return self._json


class JSONBodyRoute(APIRoute):
    """An APIRoute whose JSON body is checked by `check_content_type` and `parse_json`."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()
        if self.body_field is None:
            return handler

        async def strict_handler(request: Request) -> Response:
            check_content_type(request.headers.get("content-type"))
            strict = _StrictJSONRequest(request.scope, request.receive)
            # Read here, not inside FastAPI's body parsing, which turns every exception into a
            # bare 400: a chunked body over the limit must reach gdn_service.body_limit (413).
            await strict.body()
            return await handler(strict)

        return strict_handler
