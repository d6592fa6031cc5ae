"""What the architecture configs share: a plain dict for checkpoints, and back."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

_C = TypeVar("_C", bound="DictConfig")


class DictConfig:
    """``to_dict`` / ``from_dict`` of a frozen dataclass config; ``from_dict`` refuses keys the class does
    not know (a checkpoint of another version) with a ``ValueError`` naming them."""

    _what = "config"  # for the message: "encoder config", ...

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls: type[_C], d: dict[str, Any]) -> _C:
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        if unknown:
            raise ValueError(f"unknown {cls._what} keys: {sorted(unknown)}")
        return cls(**d)
