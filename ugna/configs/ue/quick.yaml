# Tests and smoke runs: a few epochs of a narrower network (seconds on the tiny world).
epochs: 3
batch_size: 8
feat_width: 32
image_feature_width: 64
out_width: 64
threads: 1
