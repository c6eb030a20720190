"""cabletrack's live service: sources -> detector worker -> sinks (Rerun, WebSocket/MJPEG, REST)."""
