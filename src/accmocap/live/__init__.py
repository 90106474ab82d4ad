"""The live view: a local web page (no CDN, works offline) showing a stream as it is captured."""

from .server import LiveServer, model_json

__all__ = ["LiveServer", "model_json"]
