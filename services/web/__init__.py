"""The operator's situation display: one page in the browser, served by the tracking service
itself (``mpc-track run`` and ``serve``) over HTTP + WebSocket, and by ``mpc-track view`` over a
recorded run directory (see :mod:`mpc_track.services.web.server`)."""

from mpc_track.services.web.server import DisplayServer, HttpSettings, parse_http_address
from mpc_track.services.web.sources import LiveSource, RecordingSource, run_with_display, view_run_directory

__all__ = ["DisplayServer", "HttpSettings", "LiveSource", "RecordingSource", "parse_http_address",
           "run_with_display", "view_run_directory"]
