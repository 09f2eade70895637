"""The tau schema of a learned head: the names of the 4 side-feature channels it reads.

Every producer of tau names its channels: the synthetic pairs
(:data:`twoview.data.SYNTHETIC_TAU_SCHEMA`), and each matcher (its ``tau_schema``, carried by
its :class:`~twoview.models.matchers.Matches` and by the items of
:class:`twoview.data.MatchedPairs`). A head records the schema it is trained on (a
constructor argument, so it is stored with the model config in every checkpoint) and refuses
tau of another schema, also when the widths agree. A head config without ``tau_schema``
(every checkpoint written before schemas existed) reads synthetic tau.

Example:
    >>> check_tau_schema(SYNTHETIC_TAU_SCHEMA, batch["tau_schema"])  # a list, one per pair
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from twoview.data import SYNTHETIC_TAU_SCHEMA
from twoview.errors import UsageError

__all__ = ["SYNTHETIC_TAU_SCHEMA", "check_tau_schema", "resolve_tau_schema"]

TAU_WIDTH = len(SYNTHETIC_TAU_SCHEMA)


def resolve_tau_schema(tau_schema: Sequence[str] | None) -> tuple[str, ...]:
    """A head's schema argument as a tuple of 4 names; None is the synthetic schema.

    Raises:
        ValueError: unless 4 distinct non-empty strings (or None) are given.
    """
    if tau_schema is None:
        return SYNTHETIC_TAU_SCHEMA
    if isinstance(tau_schema, str):
        raise UsageError(f"tau_schema: expected {TAU_WIDTH} channel names, got the string "
                         f"{tau_schema!r}")
    names = tuple(str(c) for c in tau_schema)
    if len(names) != TAU_WIDTH or len(set(names)) != TAU_WIDTH or not all(names):
        raise UsageError(f"tau_schema: expected {TAU_WIDTH} distinct channel names, got "
                         f"{list(names)}")
    return names


def check_tau_schema(expected: Sequence[str], given: Any, use_tau: bool = True) -> None:
    """Refuse tau whose schema differs from a head's.

    Args:
        expected: the head's schema (:func:`resolve_tau_schema` output).
        given: the schema of the tau passed in: None (not stated, not checked), one
            sequence of channel names, or a list of them or None, one per pair (the
            ``tau_schema`` of a ``collate_pairs`` batch).
        use_tau: False when the head zeroes tau (the ablation): nothing is read, nothing
            checked.

    Raises:
        ValueError: one line naming both schemas, when a stated schema differs.
    """
    if given is None or not use_tau:
        return
    schemas = [given] if all(isinstance(c, str) for c in given) else list(given)
    expected = tuple(expected)
    for schema in schemas:
        if schema is not None and tuple(schema) != expected:
            raise UsageError(
                f"tau schema mismatch: the head reads tau {list(expected)} but was given tau "
                f"{list(schema)}; use a head trained on these matches (model.tau_schema)")
