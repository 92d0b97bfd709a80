"""The viewer suite: frame time of mitvol view after a change. Entry: viewer_frame_time.py."""
