"""Rerun replays of NBV episodes: the recorder, the blueprint it sends, and serving a recording to a browser."""

from gennbv_warp.replay.blueprint import replay_blueprint
from gennbv_warp.replay.recorder import ReplayRecorder, camera_axes
from gennbv_warp.replay.serve import serve_web, viewer_url

__all__ = ["ReplayRecorder", "camera_axes", "replay_blueprint", "serve_web", "viewer_url"]
