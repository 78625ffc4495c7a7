"""Starting uvicorn, with an access log that never shows a token.

Where a browser cannot send a header (EventSource, a viewer fetching a recording, a download link) the token rides
in the query, `?access_token=dsc_...`, and uvicorn's access log prints every request's path with its query.
`RedactTokens` replaces the value of every token-like query parameter (`access_token`, `token`, `*_token`, in
any case or percent-encoding the app would accept) with `***` before any handler sees the record.
"""

from __future__ import annotations

import logging
from typing import Any
from urllib.parse import unquote_plus

ACCESS_LOGGER = "uvicorn.access"
MASK = "***"


def _is_token_name(name: str) -> bool:
    name = unquote_plus(name).strip().lower()
    return name == "token" or name.endswith("_token")


def redact_query(target: str) -> str:
    """`/path?access_token=dsc_x&b=1` -> `/path?access_token=***&b=1`; anything without a query as it is."""
    path, mark, query = target.partition("?")
    if not mark:
        return target
    parts = []
    for part in query.split("&"):  # as the app splits it (a raw '#' is no fragment here: it reaches the app)
        name, equals, _value = part.partition("=")
        parts.append(f"{name}={MASK}" if equals and _is_token_name(name) else part)
    return f"{path}?{'&'.join(parts)}"


class RedactTokens(logging.Filter):
    """On the `uvicorn.access` logger, whose records carry (client, method, path with query, HTTP version,
    status) as args; every string argument is redacted, so a change in that tuple's order cannot leak."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(redact_query(a) if isinstance(a, str) and "?" in a else a for a in record.args)
        return True


def install_redaction() -> None:
    """Add the filter to uvicorn's access logger once (after uvicorn configured its logging, which keeps it)."""
    logger = logging.getLogger(ACCESS_LOGGER)
    if not any(isinstance(f, RedactTokens) for f in logger.filters):
        logger.addFilter(RedactTokens())


def uvicorn_server(app: Any, host: str, port: int, **options: Any) -> Any:
    """The one way the service starts uvicorn in one process (`discern serve`): configured, then its access
    log redacted."""
    import uvicorn

    config = uvicorn.Config(app, host=host, port=port, log_level="info", **options)  # configures logging
    install_redaction()
    return uvicorn.Server(config)


def run_api_processes(factory: str, host: str, port: int, processes: int) -> None:
    """Serve `factory` ("module:function", which builds the app and redacts its log in each process) from
    `processes` processes that share one listening socket, until SIGINT or SIGTERM. A port that cannot be
    bound exits with uvicorn's startup failure code (3)."""
    import uvicorn
    from uvicorn.supervisors import Multiprocess

    config = uvicorn.Config(factory, factory=True, host=host, port=port, workers=processes, log_level="info")
    install_redaction()
    Multiprocess(config, sockets=[config.bind_socket()]).run()
