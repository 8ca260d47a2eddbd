"""Feedback from people: a durable queue of queries and answers (``store``) and the web page that serves it."""

from bridge.feedback.store import ANSWERS, AlreadyAnswered, Query, QueryStore

__all__ = ["ANSWERS", "AlreadyAnswered", "Query", "QueryStore"]
