"""What a request to the labelling server may contain: the answer's body and its fields."""

from __future__ import annotations

import json

from starlette.exceptions import HTTPException
from starlette.requests import Request

from bridge.feedback.store import ANSWERS

MAX_BODY_BYTES = 16_384  # an answer is about 80 bytes; anything much larger is not one
MAX_LABELLER_CHARS = 100
SQLITE_MAX_ID = 2**63 - 1  # larger ids cannot be stored, so no such query exists


async def read_body(request: Request) -> dict:
    """The request's JSON object, or a 400/413 that says what is wrong with it."""
    too_large = HTTPException(413, f"the body is larger than {MAX_BODY_BYTES} bytes; an answer is a small JSON object")
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > MAX_BODY_BYTES:
        raise too_large
    raw = b""
    async for chunk in request.stream():
        raw += chunk
        if len(raw) > MAX_BODY_BYTES:
            raise too_large
    try:
        body = json.loads(raw)
    except (ValueError, RecursionError) as err:  # bad JSON or UTF-8, a 5000-digit number, [[[[…]]]]
        raise HTTPException(400, f"the body is not valid JSON ({err}); send "
                                 '{"query_id": <int>, "answer": "top"|"same"|"bottom"|"not_sure"}') from None
    if not isinstance(body, dict):
        raise HTTPException(400, f"the body must be a JSON object, got {type(body).__name__}")
    return body


def parse_answer(body: dict) -> tuple[int, str, str]:
    """``(query_id, answer, labeller)`` from an answer's body, or a 404/422 naming the bad field."""
    query_id, answer, labeller = body.get("query_id"), body.get("answer"), body.get("labeller", "")
    if isinstance(query_id, bool) or not isinstance(query_id, int):
        raise HTTPException(422, f"query_id must be an integer, got {query_id!r}")
    if not 1 <= query_id <= SQLITE_MAX_ID:
        raise HTTPException(404, f"no query {query_id} in this run")
    if not isinstance(answer, str) or answer not in ANSWERS:
        raise HTTPException(422, f"answer must be one of {', '.join(ANSWERS)}; got {answer!r}")
    if labeller is None:
        labeller = ""
    if not isinstance(labeller, str) or len(labeller) > MAX_LABELLER_CHARS or not is_text(labeller):
        raise HTTPException(422, f"labeller must be a UTF-8 string of at most {MAX_LABELLER_CHARS} characters")
    unknown = sorted(set(body) - {"query_id", "answer", "labeller"})
    if unknown:
        raise HTTPException(422, f"unknown field(s) {', '.join(unknown)}; allowed: query_id, answer, labeller")
    return query_id, answer, labeller


def is_text(value: str) -> bool:
    """Whether ``value`` can be stored as UTF-8 (JSON lets a lone surrogate such as ``"\\udcff"`` through)."""
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True
