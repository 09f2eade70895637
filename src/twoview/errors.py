"""The error every layer raises for a problem with what the user asked for.

A :class:`UsageError` is a bad config value, an unknown name or an input file that cannot be
used (corrupt, of the wrong kind, inconsistent). train.py, eval.py and
scripts/build_match_cache.py print it as one line (:func:`one_line_errors`),
as they do a missing file; every other exception is taken for a bug and keeps its traceback.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from omegaconf.errors import InterpolationToMissingValueError, MissingMandatoryValue

__all__ = ["UsageError", "first_line", "one_line_errors", "usage_error_of"]


class UsageError(ValueError):
    """A user-facing problem, reported as one line by the entry points.

    A ValueError, so code that catches ValueError (and tests that expect one) still does.
    """


def usage_error_of(err: BaseException) -> BaseException | None:
    """The usage error (a :class:`UsageError` or a FileNotFoundError) that ``err`` is or was
    raised from, e.g. under Hydra's InstantiationException; None for a bug."""
    cause: BaseException | None = err
    for _ in range(32):  # a __cause__ chain is short; never loop on a cyclic one
        if cause is None or isinstance(cause, UsageError | FileNotFoundError):
            return cause
        cause = cause.__cause__
    return None


def first_line(err: BaseException) -> str:
    """The first line of ``err``; for a data-loader worker's copy ("Caught X in DataLoader
    worker ...", its traceback, "X: message"), the message of the last."""
    lines = str(err).strip().splitlines() or [type(err).__name__]
    if not lines[0].startswith("Caught "):
        return lines[0]
    kind = type(err)
    for name in (f"{kind.__module__}.{kind.__qualname__}", kind.__name__):
        if lines[-1].startswith(f"{name}: "):
            return lines[-1][len(name) + 2:]
    return lines[-1]


@contextmanager
def one_line_errors(prog: str) -> Iterator[None]:
    """Usage errors become a one-line exit message of ``prog``; a bug keeps its traceback.

    One line for a :func:`usage_error_of` (a :class:`UsageError` or a missing file, also when
    raised in a constructor Hydra instantiates or in a data-loader worker) and for a
    required (``???``) setting left unset. Every other exception propagates unchanged, a
    ValueError or RuntimeError from deep code included. HYDRA_FULL_ERROR=1 keeps the
    traceback of usage errors too.
    """
    try:
        yield
    except Exception as err:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        if isinstance(err, MissingMandatoryValue | InterpolationToMissingValueError):
            reason = str(err).splitlines()[0]
            sys.exit(f"{prog}: a required setting is missing ({reason}); set it on the "
                     "command line, e.g. data.root=PATH data.index=PATH (see data/README.md)")
        usage = usage_error_of(err)
        if usage is None:
            raise
        hint = "" if isinstance(usage, UsageError) else " (HYDRA_FULL_ERROR=1 for the traceback)"
        sys.exit(f"{prog}: {first_line(usage)}{hint}")
