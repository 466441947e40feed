"""The result store: SQLite (default) or any SQLAlchemy URL.  See docs/schema.md for the schema."""

from .store import (
    EvalRow,
    MetricRow,
    ResultStore,
    RunLost,
    RunRecord,
    StoreOpenError,
    StoreURLError,
    heartbeat_limit,
    redact,
    scrub,
    url_secrets,
    validate_url,
)

__all__ = ["EvalRow", "MetricRow", "ResultStore", "RunLost", "RunRecord",
           "StoreOpenError", "StoreURLError",
           "heartbeat_limit", "redact", "scrub", "url_secrets", "validate_url"]
