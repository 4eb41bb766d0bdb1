"""
Progress of a long tool run: a ``tqdm`` bar on a terminal, nothing elsewhere.

The bar shows only once the work has taken :data:`SHOW_AFTER` seconds, so
that a quick run prints nothing extra, and never when standard error is
not a terminal (a log, a pipe, a test), where a bar would be noise.
"""

import sys

# Seconds of work before a bar appears.
SHOW_AFTER = 2.0


def progress_bar(total=None, unit='it', description=None, stream=None):
    """
    Return a ``tqdm`` bar on ``stream`` (default standard error), off unless it is a terminal.

    ``total`` units of work (None: unknown, the bar counts); use it as
    ``tqdm``: ``update(n)``, ``set_postfix_str``, ``close`` (or ``with``).
    """
    from tqdm import tqdm
    stream = sys.stderr if stream is None else stream
    return tqdm(total=total, unit=unit, desc=description, file=stream, delay=SHOW_AFTER,
                disable=not _is_terminal(stream), dynamic_ncols=True, leave=False)


def _is_terminal(stream):
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # a closed or a stand-in stream
        return False
