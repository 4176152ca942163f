"""Python client of the shaker daemon (docs/api.md), and readers of what a run leaves behind.

    from shaker_client import Client
    with Client() as c:                       # the unix socket: $SHAKER_SOCKET or shaker-data/shaker.sock
        queued = c.submit("examples/smoke-sim.toml", start=True)
        entry = c.wait(queued.item.uid)       # the run's history entry once it has ended

Every request of the API is a method of :class:`Client` of the same name; replies and events
are the classes of :mod:`shaker_client.messages`, generated from docs/api-schema.json (the
schema ``shaker api schema`` prints) and validated against it. Readers of scan.json, scan.csv,
trial journals and MCAP recordings are in :mod:`shaker_client.readers`.
"""

from . import messages
from .client import DEFAULT_SOCKET, Client, Reconnected, check_reply
from .errors import ConnectionFailed, DaemonError, Refused, SchemaError, ShakerError
from .readers import (
    journal_records,
    read_recording,
    read_scan_csv,
    read_scan_json,
    read_trial_journal,
    scan_rows,
    scan_trials,
)

__version__ = "0.1.0"

__all__ = [
    "Client", "Reconnected", "check_reply", "DEFAULT_SOCKET", "messages",
    "ShakerError", "DaemonError", "Refused", "ConnectionFailed", "SchemaError",
    "read_scan_json", "read_scan_csv", "read_trial_journal", "read_recording", "scan_rows",
    "scan_trials", "journal_records",
]
