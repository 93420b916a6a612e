"""LIBERO evaluation: environment wrapper, episode runner, stage-latched progress, reports."""
