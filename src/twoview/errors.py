"""The error every layer raises for a problem with what the user asked for.

A :class:`UsageError` is a bad config value, an unknown name or an input file that cannot be
used (corrupt, of the wrong kind, inconsistent). train.py, eval.py and
scripts/build_match_cache.py print it as one line (:func:`twoview.runner.one_line_errors`),
as they do a missing file; every other exception is taken for a bug and keeps its traceback.
"""

__all__ = ["UsageError"]


class UsageError(ValueError):
    """A user-facing problem, reported as one line by the entry points.

    A ValueError, so code that catches ValueError (and tests that expect one) still does.
    """
