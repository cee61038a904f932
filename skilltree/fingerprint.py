"""Fingerprints: short stable hashes that tie an artifact to the configuration that made it.

Which config fields a fingerprint ignores is declared once, on the field itself:

- ``field(metadata=EXECUTION)``: how fast a stage runs, not what it produces (thread counts,
  worker processes), so it is left out of every fingerprint;
- ``field(metadata=RESUME_SAFE)``: a checkpoint stays valid to resume when it changes (how often
  a loop reports or checkpoints; a budget that may be extended); it still enters the result
  fingerprint.
- ``field(metadata=OMIT_AT_DEFAULT)``: an option added after artifacts existed, whose default is
  the old behaviour; it is left out while it holds its default, so those artifacts stay valid.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import fields, is_dataclass
from typing import Any, Literal

EXECUTION: dict[str, Any] = {"fingerprint": False}
"""Field metadata: not part of any fingerprint."""
RESUME_SAFE: dict[str, Any] = {"resume": False}
"""Field metadata: part of the result fingerprint, not of the resume fingerprint."""
OMIT_AT_DEFAULT: dict[str, Any] = {"omit_at_default": True}
"""Field metadata: part of every fingerprint only when it differs from its default."""

Purpose = Literal["result", "resume"]


def fingerprint_fields(obj: Any, purpose: Purpose = "result") -> Any:
    """A dataclass (nested ones included) as a JSON-like dict without the fields its metadata
    excludes for `purpose`; any other value is returned as is."""
    if not (is_dataclass(obj) and not isinstance(obj, type)):
        return obj
    out = {}
    for f in fields(obj):
        if f.metadata.get("fingerprint", True) is False:
            continue
        if purpose == "resume" and f.metadata.get("resume", True) is False:
            continue
        value = getattr(obj, f.name)
        if f.metadata.get("omit_at_default", False) and value == f.default:
            continue
        if isinstance(value, list | tuple) and not is_dataclass(value):
            value = [fingerprint_fields(v, purpose) for v in value]
        out[f.name] = fingerprint_fields(value, purpose)
    return out


def fingerprint(obj: Any) -> str:
    """A 16-hex-digit SHA-256 of `obj` (a dataclass is first reduced by `fingerprint_fields`)."""
    blob = json.dumps(fingerprint_fields(obj), sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
