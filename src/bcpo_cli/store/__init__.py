"""The result store: SQLite (default) or any SQLAlchemy URL.  See docs/schema.md for the schema."""

from .store import EvalRow, MetricRow, ResultStore, RunRecord, StoreURLError, validate_url

__all__ = ["EvalRow", "MetricRow", "ResultStore", "RunRecord", "StoreURLError", "validate_url"]
