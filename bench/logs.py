"""How the bench library reports: every module logs to ``logging.getLogger(__name__)`` and prints nothing; the
command line (:func:`bench.cli.main`, the ``bench`` script) shows the records with :func:`show_on_std_streams`.

Levels: ``INFO`` is a command's result (tables, summaries, the files written) and goes to stdout; :data:`NOTE`
(progress notes such as a training's validation figures) and ``WARNING`` and above go to stderr. Each record is
its message alone, one line as the library wrote it. A program that uses the library sets up ``logging`` as it
likes; without any set-up Python still shows warnings on stderr.
"""

from __future__ import annotations

import logging
import sys

NOTE = logging.INFO + 5
"""A progress note that goes to stderr beside the warnings, not to the command's output on stdout."""
logging.addLevelName(NOTE, "NOTE")

LIBRARY_LOGGERS = ("bench", "refiner", "metrics", "data_manifests")


class StdStreams(logging.Handler):
    """``INFO`` and below to ``sys.stdout``, the rest to ``sys.stderr``, each looked up when a record is shown
    (so a redirected stream, e.g. a test's captured one, gets it) and flushed at once."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            stream = sys.stdout if record.levelno <= logging.INFO else sys.stderr
            stream.write(self.format(record) + "\n")
            stream.flush()
        except Exception:  # logging's own rule: a failing handler reports, never raises
            self.handleError(record)


def show_on_std_streams() -> None:
    """Show the library's records as the command line does (idempotent): ``INFO`` and up, messages only."""
    for name in LIBRARY_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(h, StdStreams) for h in logger.handlers):
            handler = StdStreams()
            handler.setFormatter(logging.Formatter("%(message)s"))
            logger.addHandler(handler)
        logger.setLevel(logging.INFO)
        logger.propagate = False
