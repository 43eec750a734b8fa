"""Closed-loop videos: ``recorder`` (``RecordingAgent``, ``VideoWriter``: one MP4 per route) and ``bev`` (the
bird's-eye view drawn beside the front camera)."""
