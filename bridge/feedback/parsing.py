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
    body = _json(raw)
    if not isinstance(body, dict):
        raise HTTPException(400, f"the body must be a JSON object, got {type(body).__name__}")
    return body


def _json(raw: bytes):
    """The JSON value in ``raw``, or a 400 that says, in the request's terms, what is wrong with it."""
    try:
        text = raw.decode("utf-8").removeprefix("\ufeff")  # JSON is UTF-8 (RFC 8259); a leading BOM may be ignored
        if "\x00" in text:  # valid UTF-8, but JSON never holds a raw NUL: this is UTF-16 or UTF-32
            raise UnicodeDecodeError("utf-8", raw, raw.index(0), raw.index(0) + 1, "a NUL byte")
        return json.loads(text)
    except UnicodeDecodeError as err:
        problem = f"it is not UTF-8 text (byte {err.start} is 0x{raw[err.start]:02x})"
    except json.JSONDecodeError as err:
        problem = "it is empty" if not err.doc.strip() else f"{err.msg} at line {err.lineno}, column {err.colno}"
    except ValueError:  # the only other ValueError json raises: an integer too long to convert
        problem = "a number in it has too many digits"
    except RecursionError:
        problem = "it is nested too deeply"
    raise HTTPException(400, f"the body is not valid JSON: {problem}; send "
                             '{"query_id": <int>, "answer": "top"|"same"|"bottom"|"not_sure", "labeller": "<name>"}')


def parse_answer(body: dict) -> tuple[int, str, str]:
    """``(query_id, answer, labeller)`` from an answer's body, or a 404/422 naming the bad field."""
    query_id, answer, labeller = body.get("query_id"), body.get("answer"), body.get("labeller", "")
    if isinstance(query_id, bool) or not isinstance(query_id, int):
        raise HTTPException(422, f"query_id must be an integer, got {query_id!r}")
    if not 1 <= query_id <= SQLITE_MAX_ID:
        raise HTTPException(404, f"no query {query_id} in this run")
    if not isinstance(answer, str) or answer not in ANSWERS:
        raise HTTPException(422, f"answer must be one of {', '.join(ANSWERS)}; got {answer!r}")
    labeller = parse_labeller(labeller)
    unknown = sorted(set(body) - {"query_id", "answer", "labeller"})
    if unknown:
        raise HTTPException(422, f"unknown field(s) {', '.join(unknown)}; allowed: query_id, answer, labeller")
    return query_id, answer, labeller


def parse_labeller(value) -> str:
    """Who answers, as given in an answer's body or ``/api/next?labeller=...`` (``None``: anonymous, ``""``).

    Raises:
        HTTPException: a 422 for anything but a UTF-8 string of at most :data:`MAX_LABELLER_CHARS` characters.
    """
    if value is None:
        return ""
    if not isinstance(value, str) or len(value) > MAX_LABELLER_CHARS or not is_text(value):
        raise HTTPException(422, f"labeller must be a UTF-8 string of at most {MAX_LABELLER_CHARS} characters")
    return value


def is_text(value: str) -> bool:
    """Whether ``value`` can be stored as UTF-8 (JSON lets a lone surrogate such as ``"\\udcff"`` through)."""
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True
