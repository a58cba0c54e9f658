# The default embedded world: exactly the WorldConfig defaults (ugna/data/synth/config.py).
# 5 scenes x 7 sessions, 256x192, ~1,200 frames.
