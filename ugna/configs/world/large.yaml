# Bigger and sharper: 8 longer streets at 320x240, denser sampling (~5,000 frames).
n_scenes: 8
street_length: 160.0
frame_spacing: 2.0
test_db_spacing: 3.0
width: 320
height: 240
props_per_scene: 20
cars_per_scene: 16
people_per_scene: 24
texture_px_per_m: 28.0
