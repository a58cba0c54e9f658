# Run preset `default`: the network preset as it is (no overrides).
