"""Every JSON error the server sends as an exception: `ZsgError` at the root, with the HTTP
`status`, the server's `error_type` and its `message` (which says what to do), and one subclass
per `error_type` (`zsg_client.errors.QueueFull` for `queue_full`, ...), so that a caller can
catch exactly what it can handle."""

from __future__ import annotations


class ZsgError(Exception):
    """An error answer of the server."""

    error_type = "error"

    def __init__(self, status: int, error_type: str, message: str, retry_after: float | None = None) -> None:
        super().__init__(f"{status} {error_type}: {message}")
        self.status = status
        self.error_type = error_type
        self.message = message
        self.retry_after = retry_after


# The server's error types (the OpenAPI schema's `ErrorType`; a test keeps the two equal).
ERROR_TYPES = [
    "invalid_multipart", "payload_too_large", "missing_field", "unknown_field", "invalid_utf8",
    "invalid_field", "empty_image", "invalid_image", "image_too_large", "empty_query", "query_too_long",
    "invalid_depth", "depth_size_mismatch", "needs_depth", "no_cloud", "too_many_streams", "invalid_frame",
    "invalid_message", "needs_query", "queue_full", "timeout", "not_ready", "inference_failed",
    "unauthorized", "forbidden", "administration_off", "not_found", "method_not_allowed", "not_a_websocket",
    "request_timeout", "capture_full", "capture_unavailable", "invalid_bundle", "model_busy", "job_running",
    "training_unavailable", "no_previous_model", "store_unavailable", "internal",
]  # fmt: skip


def _class_name(error_type: str) -> str:
    return "".join(part.capitalize() for part in error_type.split("_"))


CLASSES: dict[str, type[ZsgError]] = {t: type(_class_name(t), (ZsgError,), {"error_type": t, "__doc__": f"The server's `{t}` error."}) for t in ERROR_TYPES}
globals().update({c.__name__: c for c in CLASSES.values()})


def error(status: int, error_type: str, message: str, retry_after: float | None = None) -> ZsgError:
    """The exception for an error answer (a `ZsgError` itself for a type this client does not know)."""
    return CLASSES.get(error_type, ZsgError)(status, error_type, message, retry_after)


class StreamClosed(ZsgError):
    """The stream ended and could not be reopened within the client's reconnect attempts."""

    def __init__(self, message: str) -> None:
        super().__init__(0, "stream_closed", message)
