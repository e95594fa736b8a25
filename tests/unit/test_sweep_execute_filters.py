"""The one record of distributed's that the sweep drops (hil.sweep.execute)."""
from __future__ import annotations

import logging
import sys

from hil.sweep.execute import CALLBACK_LOGGERS, DropSyncCancelNameError, sync_cancel_bug_dropped


def _record(filename: str, function: str, error: type[BaseException]) -> logging.LogRecord:
    namespace: dict = {}
    exec(compile(f"def {function}():\n    raise {error.__name__}('x')\n", filename, "exec"),
         namespace)
    try:
        namespace[function]()
    except BaseException:  # noqa: BLE001 - whatever it raised becomes the record's exc_info
        exc_info = sys.exc_info()
    return logging.LogRecord("tornado.application", logging.ERROR, filename, 1,
                             "Exception in callback", None, exc_info)


def test_only_distributeds_sync_cancel_name_error_is_dropped():
    keep = DropSyncCancelNameError().filter
    site = "/venv/lib/python3.11/site-packages/distributed/utils.py"
    assert keep(_record(site, "cancel", NameError)) is False
    assert keep(_record(site, "cancel", ValueError)) is True
    assert keep(_record(site, "other", NameError)) is True
    assert keep(_record("/venv/site-packages/ours/utils.py", "cancel", NameError)) is True
    assert keep(logging.LogRecord("asyncio", logging.ERROR, "", 1, "no exception", None, None))


def test_the_filter_is_on_the_callback_loggers_only_while_the_client_lives(caplog):
    site = "/x/distributed/utils.py"
    with sync_cancel_bug_dropped():
        for name in CALLBACK_LOGGERS:
            logger = logging.getLogger(name)
            assert any(isinstance(f, DropSyncCancelNameError) for f in logger.filters)
            logger.handle(_record(site, "cancel", NameError))
    assert not caplog.records
    for name in CALLBACK_LOGGERS:
        assert not any(isinstance(f, DropSyncCancelNameError)
                       for f in logging.getLogger(name).filters)
