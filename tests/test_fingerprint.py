"""Fingerprints: which fields each kind of metadata leaves out."""

from __future__ import annotations

from dataclasses import dataclass, field

from skilltree.config.pretrain import PretrainConfig
from skilltree.fingerprint import (
    EXECUTION,
    OMIT_AT_DEFAULT,
    RESUME_SAFE,
    fingerprint,
    fingerprint_fields,
)


@dataclass
class Inner:
    lr: float = 1e-3
    threads: int = field(default=1, metadata=EXECUTION)


@dataclass
class Outer:
    inner: Inner = field(default_factory=Inner)
    log_every: int = field(default=10, metadata=RESUME_SAFE)
    added_later: str = field(default="old", metadata=OMIT_AT_DEFAULT)


def test_each_metadata_kind_leaves_out_its_fields() -> None:
    assert fingerprint_fields(Outer()) == {"inner": {"lr": 1e-3}, "log_every": 10}
    assert fingerprint_fields(Outer(), "resume") == {"inner": {"lr": 1e-3}}
    new = Outer(added_later="new")
    assert fingerprint_fields(new)["added_later"] == "new"
    assert fingerprint(Outer(inner=Inner(threads=8))) == fingerprint(Outer())
    assert fingerprint(new) != fingerprint(Outer())


def test_an_option_at_its_default_keeps_the_stage_one_fingerprint() -> None:
    default = fingerprint_fields(PretrainConfig())
    assert "action_norm" not in default
    assert fingerprint_fields(PretrainConfig(action_norm="std"))["action_norm"] == "std"
