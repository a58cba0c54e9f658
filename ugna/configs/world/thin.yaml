# The tiny world with railings and slender columns on its pavements: known answers for depth
# on structures one or two pixels wide (tests/test_mesh_real.py). Everything else as `tiny`.
n_scenes: 2
street_length: 36.0
street_margin: 5.0
frame_spacing: 4.0
test_db_spacing: 5.0
width: 160
height: 120
props_per_scene: 4
cars_per_scene: 3
people_per_scene: 4
texture_px_per_m: 16.0
thin_props_per_scene: 6
