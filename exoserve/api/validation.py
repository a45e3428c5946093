"""Pydantic's validation errors as a 422's ``detail`` and ``errors``, without the input.

Plain Python (no web framework): the lane and trajectory processes use it too.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

MAX_LISTED = 8  # errors spelled out in detail
MAX_ITEMS = 32  # errors listed in errors
MAX_NAME = 40  # characters of a field name in a location


def _loc(loc: tuple) -> str:
    # Field names come from the request: each is cut to MAX_NAME characters (an unknown field
    # is named so that it can be fixed, but a body of huge names is not echoed back).
    parts = [str(p) if len(str(p)) <= MAX_NAME else str(p)[:MAX_NAME] + "..." for p in loc]
    if parts and parts[0] == "body":
        parts = parts[1:]
    return ".".join(parts) or "body"


def _wearer_branches(errors: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """A ``wearer`` (a profile's name | a Wearer object) told what is wrong with it once: the
    name branch's "not a string" is dropped (the object's errors say more), the object branch's
    name leaves the location, and a value that is neither is told what it may be."""
    out: list[Mapping[str, Any]] = []
    for e in errors:
        loc = tuple(e.get("loc", ()))
        i = next(
            (k for k in range(len(loc) - 1) if loc[k] == "wearer" and loc[k + 1] in ("str", "Wearer")), None
        )
        if i is None:
            out.append(e)
            continue
        if loc[i + 1] == "str" and e.get("type") == "string_type":
            continue
        rest = loc[i + 2 :]
        fixed = {**e, "loc": loc[: i + 1] + rest}
        if not rest and e.get("type") in ("model_type", "model_attributes_type", "dict_type"):
            fixed["msg"] = "give a profile's name (see /v1/model wearer) or a wearer object"
        out.append(fixed)
    return out


def validation_errors(errors: Sequence[Mapping[str, Any]]) -> tuple[str, list[dict]]:
    """(detail, errors) from pydantic error dicts, without their inputs."""
    items = []
    errors = _wearer_branches(errors)
    for e in errors:
        if e.get("type") == "json_invalid":
            ctx = e.get("ctx") or {}
            msg = f"the body is not valid JSON ({ctx.get('error', 'malformed')})"
            items.append({"loc": "body", "msg": msg, "type": "json_invalid"})
            continue
        msg = str(e.get("msg", "invalid"))
        if e.get("type") == "missing":
            msg = "field required"
        elif e.get("type") == "extra_forbidden":
            msg = "unknown field (check the spelling; see /docs)"
        elif e.get("type") == "finite_number":
            msg = "must be a finite number (NaN and Infinity are not accepted)"
        elif e.get("type") == "union_tag_invalid":
            msg = "kind must be one of 'direction', 'band', 'matrix', 'min_stiffness'"
        items.append({"loc": _loc(tuple(e.get("loc", ()))), "msg": msg, "type": str(e.get("type"))})
        if len(items) >= MAX_ITEMS:  # a bounded answer, whatever the body
            break
    shown = "; ".join(f"{i['loc']}: {i['msg']}" for i in items[:MAX_LISTED])
    more = len(errors) - MAX_LISTED
    if more > 0:
        shown += f"; and {more} more"
    return shown or "invalid request", items
